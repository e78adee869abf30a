#!/usr/bin/env bash
# Stacking runs for one GPU setup, one phase per call of under 10 minutes (see lab/README.md).
# Usage, from the repository root: bash lab/stack_session.sh OUT_DIR PHASE [BUDGET_S] [SEEDS...]
#   sac_seeds:  `jaxrl-stack train --env stack --agent sac --preset gpu --seed S` for each seed (default
#               0 1 2), all at once on the one GPU, so their wall clock is that of a shared GPU
#   sac_triplet0: the same preset trained on every triplet (--env.triplet 0), one seed per argument
#   tdmpc_demos: `--env stack --agent tdmpc --preset gpu` (its preset's demonstrations) per seed
#   Each run stops at its last evaluation within BUDGET_S (default 540). The run folders come back in
#   OUT_DIR without their full state (state.npz), which holds the replay.
set -u
out=${1:-/tmp/gpu_out}; phase=${2:-sac_seeds}; budget=${3:-540}; shift $(( $# < 3 ? $# : 3 ))
seeds=("$@"); [ ${#seeds[@]} -gt 0 ] || seeds=(0 1 2)
mkdir -p "$out" /tmp/runs
export PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=/tmp/runs/xla_cache
export XLA_PYTHON_CLIENT_MEM_FRACTION=$(python3 -c "print(round(0.9 / ${#seeds[@]}, 3))")
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/device_$phase.txt"
case $phase in
  sac_seeds) args=(--env stack --agent sac --preset gpu) ;;
  sac_triplet0) args=(--env stack --agent sac --preset gpu --env.triplet 0) ;;
  tdmpc_demos) args=(--env stack --agent tdmpc --preset gpu) ;;
  *) echo "unknown phase $phase: sac_seeds, sac_triplet0, tdmpc_demos"; exit 2 ;;
esac
for s in "${seeds[@]}"; do
  d=/tmp/runs/$phase-s$s
  ( t0=$(date +%s); timeout $((budget + 20)) python3 -m jaxrl_stack.cli train "${args[@]}" --seed "$s" \
      --run-dir "$d" --overwrite --no-progress --time-limit "$budget" > "$out/$phase-s$s.log" 2>&1
    echo "rc $? wall_s $(( $(date +%s) - t0 ))" >> "$out/$phase-s$s.log" ) &
done
sleep 150; nvidia-smi --query-gpu=memory.used,utilization.gpu --format=csv | tee -a "$out/device_$phase.txt"
wait
for s in "${seeds[@]}"; do
  d=/tmp/runs/$phase-s$s
  mkdir -p "$out/$phase-s$s" && tar -C "$d" --exclude state.npz -cf - . | tar -C "$out/$phase-s$s" -xf -
  tail -n 3 "$out/$phase-s$s.log"
done
