#!/usr/bin/env bash
# The shortest useful GPU batch (about 5 minutes): throughput of each part at its headline size.
# Usage: bash experiments/gpu_quick.sh OUT_DIR
set -u
out=${1:-/tmp/gpu_out}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/device.txt"
run() { local limit=$1 name=$2; shift 2; echo "== $name"; timeout "$limit" "$@" 2>&1 | grep -v -i warn | tee -a "$out/$name.log" | grep '^{' ; }
run 75 sac python3 experiments/bench_loop.py --env cheetah_run --agent sac --preset gpu --steps 50 --num-envs 128 1024
run 50 stack python3 experiments/bench_stack.py --num-envs 1024 4096 --steps 100
run 60 camera python3 experiments/bench_camera.py --num-envs 1024 4096 --steps 10 --repeats 2 --parts render,render_half
run 70 tdmpc python3 experiments/bench_loop.py --env cheetah_run --agent tdmpc --preset gpu --steps 10 --num-envs 256
