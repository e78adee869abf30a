#!/usr/bin/env bash
# GPU measurements for one GPU setup, one phase per call of under 10 minutes (see lab/README.md).
# Usage, from the repository root: bash lab/gpu_session.sh OUT_DIR PHASE [BUDGET_S [OPTIONS]]
#   camera:     pixel-observation rates (bench_camera.py)
#   throughput: SAC and TD-MPC training rates next to the random-action env rate, one at a time
#   tdmpc_1_throughput: the same for TD-MPC at 1 env (gpu preset), with a time limit of BUDGET_S (200 s)
#   slac_update_parts: SLAC's model update timed part by part, next to the whole of it
#     (bench_slac_update.py --breakdown, float32, both decoder upsamplings), then the whole update with
#     and without --agent.cross_episodes, within BUDGET_S (300 s)
#   slac_update_graphs: the whole update and the model update under three XLA CUDA-graph settings,
#     within BUDGET_S (300 s)
#   slac_batch_scaling: SLAC's whole update at 1, 2, 4 and 8 times the paper's batches (256 actor-critic
#     and 32 model sequences), each in its own process of BUDGET_S / 4 (default 320 s: a process
#     spends about 40 s compiling the update on an H100)
#   slac_env_scaling: the stack_pixels training program at 64 envs with 8 updates per vectorised step
#     (an eighth of the preset's updates per env step), at the preset's batches and at twice them, next
#     to the random-action env at 64 envs, in one process within BUDGET_S (450 s: on an H100, 300 s
#     ended before the second setting, the first having spent 108 s on its first chunk)
#   tdmpc_stack_throughput: the TD-MPC stack gpu preset's training rate at 256 envs (64 updates of 512 per
#     vectorised step) next to fewer, larger updates (16 of 2048) and a smaller planner (256 samples,
#     4 iterations) and training with the policy prior (no planning), and at 1024 envs with 16 updates of 2048, within BUDGET_S (400 s)
#   seed_convs: SLAC's encoder for 2 and 4 seeds vmapped, as a sweep runs it, against one seed
#     (bench_seed_convs.py), within BUDGET_S (120 s)
#   tdmpc_256, tdmpc_16, tdmpc_1: TD-MPC on cheetah_run at 256, 16 and 1 envs (64, 4 and 1 updates per
#     vectorised step) towards 500k env steps, with the GPU to itself
#   tdmpc_16_seeds: seeds 0-4 of tdmpc_16 as one vmapped `jaxrl-stack sweep`, resumed with `train --resume`
#   slac_cheetah, slac_stack: SLAC on cheetah_run_pixels and on stack_pixels triplet 1 towards 500k env
#     steps through bench_learning.py --agent slac, with the GPU to itself. Options after BUDGET_S go to
#     the first call (e.g. --agent.conv_dtype bfloat16); a resumed call takes the saved run's own configuration.
#   slac_cheetah_seeds [SEEDS]: seeds 0..SEEDS-1 (default 2) of slac_cheetah's setting as one vmapped
#     sweep, resumed the same way (each seed keeps its own 1.23 GB replay on the GPU)
#   slac_cheetah_timed, slac_stack_timed: the same SLAC runs in one call, not resumed, through
#     bench_slac.py, which also times compile and pre-training
#   shared_sac_tdmpc: SAC (1M env steps, 16 envs) and TD-MPC (16 and 256 envs) sharing the GPU
#   shared_slac_tdmpc: SLAC (cheetah_run_pixels, stack_pixels triplet 1) and TD-MPC (1 env) sharing the GPU
#   shared_tdmpc: TD-MPC at 256 and 16 envs sharing the GPU
#     In the shared_* phases each process gets a slice of the GPU's memory, so their wall-clock times
#     are those of a shared GPU; the 1-env TD-MPC run and SLAC need the GPU to themselves to reach
#     their first evaluation within a call.
#   The TD-MPC phases, slac_cheetah, slac_stack, slac_cheetah_seeds and shared_tdmpc save their state
#   into runs/gpu and resume from it when called again while the machine is still warm, so one run spans
#   several calls; the XLA compilation cache in runs/gpu spares the later calls most of the compile time.
#   SLAC runs pre-train the model for 10k steps (the official setting is 100k) to fit one call;
#   the stack_pixels ones evaluate every 5k env steps (action repeat 1) to give a curve within one call.
#   Each run writes its JSON lines to OUT_DIR; its full log and metrics.csv end up in OUT_DIR/logs_PHASE.tgz.
#   At the end, `lab/gpu_state.sh pack` returns the unfinished saved runs small enough (one
#   TD-MPC run, not SLAC's pixel replay or a sweep) as OUT_DIR/state_part_*; put them into .gpu_state/
#   in place of the earlier ones (empty it when a call returns none) and carry it with .whl, and the
#   next call unpacks them into runs/gpu first, so a run also continues on a fresh machine. Both fit in
#   one call's 64 MiB only when .whl holds just the wheels imported here (drop mujoco_studio,
#   mujoco_studio_wasm, pyopengl, websockets and tensorboardx from it).
set -u
out=${1:-/tmp/gpu_out}
phase=${2:-throughput}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee -a "$out/device_$phase.txt"
run() { local limit=$1 name=$2; shift 2; echo "== $name"; timeout "$limit" "$@" 2>&1 | grep -v -i warn | tee -a "$out/$name.log" | grep '^{' | cut -c1-600; }
if [ "$phase" = camera ]; then
  run 170 camera python3 experiments/bench_camera.py --num-envs 256 1024 4096 --steps 20 --repeats 2
  exit 0
fi
if [ "$phase" = throughput ]; then
  run 200 sac python3 experiments/bench_loop.py --env cheetah_run --agent sac --preset gpu --steps 50 --num-envs 128 1024
  run 90 tdmpc python3 experiments/bench_loop.py --env cheetah_run --agent tdmpc --preset gpu --steps 10 --num-envs 256
  exit 0
fi
if [ "$phase" = slac_update_parts ]; then
  limit=${3:-300}
  run $((limit * 2 / 3)) slac_update_parts python3 experiments/bench_slac_update.py --dtypes float32 --upsamples transpose subpixel \
    --breakdown --steps 30
  for cross in false true; do  # the whole update with and without sequences across episode starts
    run $((limit / 6)) slac_update_parts python3 experiments/bench_slac_update.py --dtypes float32 --upsamples subpixel \
      --updates update --steps 30 --agent.cross_episodes $cross
  done
  exit 0
fi
if [ "$phase" = slac_update_graphs ]; then  # the updates under XLA's CUDA-graph settings: its default, none, and
  limit=${3:-300}                    # the default plus whole while loops (the training loop's too) as graphs
  for flags in "" "--xla_gpu_enable_command_buffer=" "--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"; do
    XLA_FLAGS="$flags" run $((limit / 3)) slac_update_graphs python3 experiments/bench_slac_update.py --dtypes float32 \
      --upsamples subpixel --steps 30  # each JSON line records its XLA_FLAGS
  done
  exit 0
fi
if [ "$phase" = slac_batch_scaling ]; then
  limit=${3:-320}
  for k in 1 2 4 8; do
    run $((limit / 4)) slac_batch_scaling python3 experiments/bench_slac_update.py --dtypes float32 --upsamples subpixel \
      --updates update --steps 20 --agent.batch_size $((256 * k)) --agent.model_batch_size $((32 * k))
  done
  exit 0
fi
if [ "$phase" = slac_env_scaling ]; then
  limit=${3:-450}
  run "$limit" slac_env_scaling python3 experiments/bench_loop.py --env stack_pixels --agent slac --preset gpu \
    --num-envs 64 --steps 16 --train.updates_per_step 8 --variant agent.batch_size=512,agent.model_batch_size=64
  exit 0
fi
if [ "$phase" = tdmpc_stack_throughput ]; then
  limit=${3:-400}
  run $((limit * 2 / 3)) tdmpc_stack_throughput python3 experiments/bench_loop.py --env stack --agent tdmpc --preset gpu \
    --num-envs 256 --steps 10 --variant train.updates_per_step=16,agent.batch_size=2048 \
    --variant agent.num_samples=256,agent.num_elites=32,agent.iterations=4 --variant agent.plan_explore=false
  run $((limit / 3)) tdmpc_stack_throughput python3 experiments/bench_loop.py --env stack --agent tdmpc --preset gpu \
    --num-envs 1024 --steps 10 --train.updates_per_step 16 --agent.batch_size 2048
  exit 0
fi
if [ "$phase" = seed_convs ]; then
  limit=${3:-120}
  for seeds in 2 4; do run $((limit / 2)) seed_convs python3 experiments/bench_seed_convs.py --seeds $seeds; done
  exit 0
fi
if [ "$phase" = tdmpc_1_throughput ]; then  # 1-env TD-MPC training rate alone (planning + 1 update per agent step)
  run "${3:-200}" tdmpc_1_throughput python3 experiments/bench_loop.py --env cheetah_run --agent tdmpc --preset gpu --steps 200 --num-envs 1
  exit 0
fi
if [ "${phase#shared_}" != "$phase" ]; then
  # Several programs share the GPU and compile at once: a slice of memory each, no autotuning.
  export XLA_PYTHON_CLIENT_MEM_FRACTION=0.2
  export XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_autotune_level=0"
fi
budget=${3:-540}
mkdir -p runs/gpu
bash lab/gpu_state.sh unpack .gpu_state runs/gpu  # runs saved by an earlier call, maybe on another machine
export JAX_COMPILATION_CACHE_DIR=$PWD/runs/gpu/xla_cache
learn() {  # learn NAME [bench_learning.py options]: one run towards 500k env steps, in the background,
           # saved into runs/gpu and resumed from there; it stops itself (and saves) at the last
           # evaluation whose next chunk would pass its budget
  local name=$1; shift
  ( timeout $((budget - 10)) python3 experiments/bench_learning.py --budget-s $((budget - 25)) --total-steps 500000 \
      --out-dir runs/gpu --resume --train.save_state true "$@" 2>&1 | tee "$out/$name.log" | grep '^{' > "$out/$name.jsonl" ) &
}
tdmpc() {  # tdmpc NUM_ENVS UPDATES_PER_STEP [options]
  local n=$1 k=$2; shift 2
  learn tdmpc_$n --num-envs $n --updates-per-step $k "$@"
}
# The SLAC runs resumed across calls: 8 envs, 10k pre-training steps, both policies evaluated; the state
# (1.23 GB of pixel replay per seed, seconds to write) is saved only when the call's budget ends it.
slac_setting=(--agent slac --num-envs 8 --agent.pretrain_steps 10000 --train.save_state_every 0 --train.eval_sampled true)
slac_resumable() {  # slac_resumable NAME ENV [options]
  local name=$1 env=$2; shift 2
  learn $name --env $env "${slac_setting[@]}" "$@"
}
seeds_resumable() {  # seeds_resumable NAME RUN_DIR SEEDS [sweep options]: seeds 0..SEEDS-1 as one vmapped sweep towards
                     # 500k env steps in the background, saved at the call's time limit and resumed from RUN_DIR
  local name=$1 d=$2 n=$3 cmd; shift 3
  if [ -e "$d/state.npz" ]; then cmd=(train --resume "$d")
  else cmd=(sweep --seeds "$n" --seed 0 --preset gpu --total-steps 500000 --run-dir "$d" --overwrite --train.save_state true
            --train.checkpoint false "$@"); fi
  ( timeout $((budget - 10)) python3 -m jaxrl_stack.cli "${cmd[@]}" --time-limit $((budget - 40)) --no-progress \
      > "$out/$name.log" 2>&1 ) &
}
slac() {  # slac ENV NAME [overrides]
  local env=$1 name=$2; shift 2
  ( timeout $((budget - 10)) python3 experiments/bench_slac.py --env $env "$@" --budget-s $((budget - 30)) \
      --pretrain-steps 10000 --total-steps 500000 2>&1 | tee "$out/slac_${name}_timed.log" | grep '^{' | cut -c1-1500 > "$out/slac_${name}_timed.jsonl" ) &
}
stack_curve=(--env.triplet 1 --train.eval_every 5000)  # the stack_pixels SLAC runs: triplet 1, a curve within one call
case $phase in
  shared_sac_tdmpc)  # SAC 1M env steps at 16 envs, TD-MPC at 16 and 256 envs
    ( timeout $((budget - 10)) python3 -m jaxrl_stack.cli train --env cheetah_run --agent sac --preset gpu --num-envs 16 \
        --run-dir /tmp/sac16 --no-progress --train.checkpoint false > /tmp/sac16.log 2>&1 ) &
    tdmpc 16 4; tdmpc 256 64 ;;
  shared_slac_tdmpc)  # SLAC on cheetah_run_pixels and stack_pixels triplet 1, TD-MPC at 1 env
    slac cheetah_run_pixels cheetah; slac stack_pixels stack --env.triplet 1; tdmpc 1 1 ;;
  # One run with the GPU to itself (time-slicing hurts the small, latency-bound kernels most):
  tdmpc_256) tdmpc 256 64 ;;
  tdmpc_16) tdmpc 16 4 ;;
  tdmpc_16_seeds)  # seeds 0-4 of the 16-env setting
    seeds_resumable tdmpc_16_seeds runs/gpu/cheetah_run-tdmpc-n16-k4-seeds5 5 --env cheetah_run --agent tdmpc \
      --num-envs 16 --train.updates_per_step 4 ;;
  slac_cheetah_seeds) seeds_resumable slac_cheetah_seeds runs/gpu/cheetah_run_pixels-slac-n8-seeds${4:-2} ${4:-2} \
      --env cheetah_run_pixels "${slac_setting[@]}" ;;
  tdmpc_1) tdmpc 1 1 ;;
  slac_cheetah_timed) slac cheetah_run_pixels cheetah ;;
  # SLAC towards 500k env steps across calls, saved and resumed like tdmpc_1.
  slac_cheetah) slac_resumable slac_cheetah cheetah_run_pixels "${@:4}" ;;
  slac_stack_timed) slac stack_pixels stack "${stack_curve[@]}" ;;
  slac_stack) slac_resumable slac_stack stack_pixels "${stack_curve[@]}" ;;
  shared_tdmpc) tdmpc 256 64; tdmpc 16 4 ;;
  *) echo "unknown phase $phase: camera, throughput, tdmpc_1_throughput, slac_update_parts, slac_update_graphs, slac_batch_scaling, slac_env_scaling, tdmpc_stack_throughput," \
       "seed_convs, tdmpc_256, tdmpc_16, tdmpc_16_seeds, tdmpc_1, slac_cheetah, slac_stack, slac_cheetah_seeds," \
       "slac_cheetah_timed, slac_stack_timed, shared_sac_tdmpc, shared_slac_tdmpc, shared_tdmpc"; exit 2 ;;
esac
sleep 120; nvidia-smi --query-gpu=memory.used,utilization.gpu --format=csv
wait
cp /tmp/sac16/metrics.csv "$out/sac16_metrics.csv" 2>/dev/null && tail -n 5 /tmp/sac16.log
for d in runs/gpu/*/; do
  [ -e "$d/metrics.csv" ] && cp "$d/metrics.csv" "$out/$(basename "$d").csv"
  [ -e "$d/summary.csv" ] && cp "$d/summary.csv" "$out/$(basename "$d")_summary.csv"  # a sweep: mean and std over seeds
  for m in "$d"/seed_*/metrics.csv; do [ -e "$m" ] && cp "$m" "$out/$(basename "$d")_$(basename "$(dirname "$m")").csv"; done
done
tail -n 3 "$out"/*.jsonl; tail -n 3 "$out/sac16_metrics.csv" 2>/dev/null
bash lab/gpu_state.sh pack runs/gpu "$out" || true  # the unfinished runs, to carry to the next call
# At most 8 files come back from a call: the logs and metrics go into one archive.
logs=$(cd "$out" && ls *.log *.csv 2>/dev/null)
[ -n "$logs" ] && (cd "$out" && tar -czf "logs_$phase.tgz" $logs && rm -f $logs)
true
