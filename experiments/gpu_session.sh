#!/usr/bin/env bash
# GPU measurements in two calls of under 10 minutes each.
# Usage: bash experiments/gpu_session.sh OUT_DIR throughput|learning
#   throughput: camera, SAC and TD-MPC throughput, one benchmark at a time
#   learning:   SAC (1M env steps), TD-MPC (1, 16, 256 envs) and SLAC (cheetah_run_pixels,
#               stack_pixels) learning runs, all at once on the one GPU: each process gets a
#               slice of GPU memory, and the wall-clock times are those of a shared GPU.
set -u
out=${1:-/tmp/gpu_out}
phase=${2:-throughput}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee -a "$out/device_$phase.txt"
run() { local limit=$1 name=$2; shift 2; echo "== $name"; timeout "$limit" "$@" 2>&1 | grep -v -i warn | tee -a "$out/$name.log" | grep '^{' | cut -c1-600; }
if [ "$phase" = throughput ]; then
  run 170 camera python3 experiments/bench_camera.py --num-envs 256 1024 4096 --steps 20 --repeats 2
  run 200 sac python3 experiments/bench_loop.py --env cheetah_run --agent sac --preset gpu --steps 50 --num-envs 128 1024
  run 90 tdmpc python3 experiments/bench_loop.py --env cheetah_run --agent tdmpc --preset gpu --steps 10 --num-envs 256
  exit 0
fi
export XLA_PYTHON_CLIENT_MEM_FRACTION=0.12
export XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_autotune_level=0"  # six programs compile at once: no autotuning
budget=${3:-540}
( timeout $((budget - 10)) python3 -m jaxrl_stack.cli train --env cheetah_run --agent sac --preset gpu --num-envs 16 \
    --run-dir /tmp/sac16 --no-progress --train.checkpoint false > /tmp/sac16.log 2>&1 ) &
for n in 1 16 256; do
  case $n in 1) ups=1;; 16) ups=4;; 256) ups=64;; esac
  ( timeout $((budget - 10)) python3 experiments/bench_tdmpc.py --num-envs $n --updates-per-step $ups \
      --budget-s $((budget - 40)) --total-steps 500000 2>&1 | grep '^{' > "$out/tdmpc_$n.jsonl" ) &
done
( timeout $((budget - 10)) python3 experiments/bench_slac.py --env cheetah_run_pixels --budget-s $((budget - 30)) \
    --pretrain-steps 10000 --total-steps 500000 2>&1 | grep '^{' | cut -c1-1500 > "$out/slac_cheetah.jsonl" ) &
( timeout $((budget - 10)) python3 experiments/bench_slac.py --env stack_pixels --env.triplet 1 --budget-s $((budget - 30)) \
    --pretrain-steps 10000 --total-steps 500000 2>&1 | grep '^{' | cut -c1-1500 > "$out/slac_stack.jsonl" ) &
sleep 120; nvidia-smi --query-gpu=memory.used,utilization.gpu --format=csv
wait
cp /tmp/sac16/metrics.csv "$out/sac16_metrics.csv" 2>/dev/null; tail -n 5 /tmp/sac16.log
tail -n 3 "$out"/*.jsonl; tail -n 3 "$out/sac16_metrics.csv" 2>/dev/null
