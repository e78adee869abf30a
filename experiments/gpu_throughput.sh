#!/usr/bin/env bash
# Throughput benchmarks for the GPU machine, each under its own time limit.
# Usage: bash experiments/gpu_throughput.sh OUT_DIR [quick]
#   full  (about 10 min): SAC, stack, camera, TD-MPC throughput and a 1M-step SAC run on cheetah_run
#   quick (about 5 min):  the headline sizes only, fewer timed steps
set -u
out=${1:-/tmp/gpu_out}
mode=${2:-full}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/device.txt"
run() { local limit=$1 name=$2; shift 2; echo "== $name"; timeout "$limit" "$@" 2>&1 | grep -v -i warn | tee -a "$out/$name.log" | grep '^{' ; }
if [ "$mode" = quick ]; then
  run 75 sac python3 experiments/bench_loop.py --env cheetah_run --agent sac --preset gpu --steps 50 --num-envs 128 1024
  run 50 stack python3 experiments/bench_stack.py --num-envs 1024 4096 --steps 100
  run 60 camera python3 experiments/bench_camera.py --num-envs 1024 4096 --steps 10 --repeats 2 --parts render,render_half
  run 70 tdmpc python3 experiments/bench_loop.py --env cheetah_run --agent tdmpc --preset gpu --steps 10 --num-envs 256
  exit 0
fi
run 80 sac python3 experiments/bench_loop.py --env cheetah_run --agent sac --preset gpu --steps 100 --num-envs 128 1024
run 60 stack python3 experiments/bench_stack.py --num-envs 1024 4096 --steps 200
run 190 camera python3 experiments/bench_camera.py --num-envs 256 1024 4096 --steps 20 --repeats 3
run 90 tdmpc python3 experiments/bench_loop.py --env cheetah_run --agent tdmpc --preset gpu --steps 20 --num-envs 16 256
run 130 sac_learn python3 -m jaxrl_stack.cli train --env cheetah_run --agent sac --preset gpu --run-dir /tmp/sac128 --no-progress --train.checkpoint false
cp /tmp/sac128/metrics.csv "$out/sac_cheetah_128.csv" 2>/dev/null
