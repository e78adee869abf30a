#!/usr/bin/env bash
# Learning runs for the GPU machine under a wall-clock budget (one 10-minute call).
# Usage: bash experiments/gpu_learning.sh OUT_DIR
set -u
out=${1:-/tmp/gpu_out}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name --format=csv,noheader | tee "$out/device_learning.txt"
python3 experiments/bench_tdmpc.py --num-envs 16 256 --updates-per-step 4 64 --budget-s 150 150 \
    --total-steps 500000 2>&1 | grep '^{' | tee "$out/tdmpc_learning.jsonl"
timeout 250 python3 experiments/bench_slac.py --env cheetah_run_pixels --budget-s 230 --pretrain-steps 10000 \
    --total-steps 100000 2>&1 | grep '^{' | cut -c1-800 | tee "$out/slac_cheetah.jsonl"
