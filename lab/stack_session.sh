#!/usr/bin/env bash
# Stacking training runs for one GPU setup in one call of under 10 minutes (see lab/README.md), all
# started at once, so their wall clock is that of a shared GPU, or one after another (SEQUENTIAL=1).
# Usage, from the repository root: bash lab/stack_session.sh OUT_DIR BUDGET_S JOB:SEED [JOB:SEED ...]
# JOB:SxK runs seeds S .. S+K-1 of a job as one vmapped program (jaxrl-stack sweep --seeds K --seed S), in
# runs/stack/JOB-sSxK/seed_N.
#   sac:S            jaxrl-stack train --env stack --agent sac --preset gpu --seed S (no demonstrations; the
#                    preset's curriculum starts 20 % of training episodes each with red held, with the open
#                    gripper around it and with red held over blue; features that barely vary held at their mean)
#   sac_curriculum3:S the sac job as it was before the preset held its constant features
#                    (--agent.constant_obs_std 0); every SAC job below but sac_const starts from it
#   sac_curriculum:S the same with two of the starts (--env.above 0)
#   sac_all:S        the sac job on every triplet (--env.triplet 0)
#   sac_all_held:S   the sac job as it is on every triplet (--env.triplet 0), which holds the sizes too
#   sac_all_held_no_ln:S the sac_all_held job without LayerNorm in the critics (--agent.critic_layer_norm false)
#   sac_all_wide:S   the sac_all job with twice the widths (--agent.hidden 512,512,512
#                    --agent.critic_hidden 1024,1024,512)
#   sac_all_wide_no_ln:S the sac_all_wide job without LayerNorm in the critics (--agent.critic_layer_norm false)
#   sac_all_wide_no_ln_fallen:S the sac_all_wide_no_ln job with a tenth of training episodes starting with red on
#                    its side (--env.fallen 0.1), as that job's failures on triplets 4 and 5 mostly follow a fall
#   sac_tripletK:S   the sac_curriculum3 job on triplet K (1-5) alone (--env.triplet K): a specialist, so that
#                    the every-triplet agents' shortfall there can be split into the mixture's cost and the
#                    task's; the labellers of dagger_specialists
#   sac_tripletK_no_ln:S the sac_tripletK job without LayerNorm in the critics (--agent.critic_layer_norm false),
#                    which on triplet 1 (sac_no_ln) ended 13 points above the preset's seeds
#   sac_all_utd16:S  the sac_all job with 16 updates per vectorised step (--train.updates_per_step 16)
#   sac_all_wide_w45:S the sac_all_wide job drawing triplets 4 and 5 more often and 2 less often
#                    (--env.triplet_weights 1,0.5,1,1.5,2)
#   sac_demos:S      the sac job with demonstrations instead of the curriculum: 52 of the 1024 envs act with
#                    the scripted oracle (--train.demo_envs 52 --env.held 0 --env.pregrasp 0 --env.above 0)
#   sac_demos_triplet0:S the sac_demos job on every triplet (--env.triplet 0)
#   sac_all_demos:S  the sac_all job (curriculum kept) with 52 of the 1024 envs acting with the oracle
#                    (--train.demo_envs 52)
#   sac_nstep1:S     the sac job with 1-step returns (--agent.n_step 1)
#   sac_no_ln:S      the sac job without LayerNorm in the critics (--agent.critic_layer_norm false)
#   sac_stacked:S    the sac job with the twin critics as one vmapped MLP (--agent.critic_stacked true)
#   sac_no_sizes:S   the sac job (triplet 1) blind to the objects' sizes, features 51-59, which are constant on
#                    triplet 1 and new on the others (--agent.ignore_obs 51,...,59)
#   sac_const:S      the sac job with the option it now has spelled out (triplet 1): the features that barely
#                    vary in its training held at their mean (--agent.constant_obs_std 0.01, the standardisation's
#                    floor: on triplet 1 the base's and the distractor's heights, their velocities and the sizes)
#   tdmpc:S          jaxrl-stack train --env stack --agent tdmpc --preset gpu --seed S (the tdmpc_curriculum_n3
#                    setting to 3.07M env steps, evaluated by planning from the policy prior; about 450 s alone on an H200,
#                    470-540 s on an H100)
#   tdmpc_prior:S    the tdmpc job at 1024 envs (52 with the oracle), 16 updates of 2048 per vectorised step,
#                    acting with the noisy policy prior in training (--agent.plan_explore false); evaluation plans,
#                    every 256k env steps
#   tdmpc_curriculum:S the tdmpc_prior job with the sac preset's curriculum instead of demonstrations
#                    (--train.demo_envs 0 --env.held 0.2 --env.pregrasp 0.2 --env.above 0.2)
#   tdmpc_curriculum_norm:S the tdmpc_curriculum job with standardised observations (--agent.obs_norm true)
#   tdmpc_curriculum_n3:S the tdmpc_curriculum job with 3-step TD targets (--agent.n_step 3), as the sac preset;
#                    its evaluations also score the noisy policy prior that acts in training (--train.eval_sampled true)
#   dagger:S         jaxrl-stack train --env stack --agent dagger --preset gpu --seed S (imitating the oracle)
#   dagger_specialists:S the dagger job on every triplet (--env.triplet 0), a 512x3 policy, no oracle envs
#                    (--train.demo_envs 0), each state labelled by the specialist of its triplet
#                    (--agent.triplet_teachers: runs/stack/sac_tripletK-s0 for K 1-5, or the five folders,
#                    comma-separated, in SPECIALISTS; run the sac_tripletK jobs first on the same machine)
#   dagger_specialist5:S the dagger_specialists job on triplet 5 alone (--env.triplet 5), labelled by the triplet-5
#                    specialist only (--agent.teacher runs/stack/sac_triplet5-s0): how near one labeller's
#                    student comes to it on that triplet, against the every-triplet student's distance there
#   dagger_specialists_big:S the dagger_specialists job with a 1024x3 policy, 16 updates per vectorised step
#                    and the learning rate decaying to a tenth over the run's 30k updates (--agent.hidden
#                    1024,1024,1024 --train.updates_per_step 16 --agent.lr_decay_updates 30000)
#   dagger_specialists_wide:S the dagger_specialists_big job at a constant learning rate (no --agent.lr_decay_updates)
#                    and twice as long (--train.total_steps 4096000): its 2.05M row tells the width and the
#                    update count from the decay, and its last rows whether more updates still help
#   dagger_pixels:S  the same policy on the two cameras (--env stack_pixels; replay 6.4 GB), 16 updates of 512
#                    frames per vectorised step
#   dagger_pixels4:S the dagger_pixels job at 4 updates per vectorised step (--train.updates_per_step 4)
#   dagger_pixels32:S the dagger_pixels job at 32 updates per vectorised step (--train.updates_per_step 32)
#   dagger_pixels_channels:S the dagger_pixels job with each camera at full width, the two on the channel
#                    axis (--env.view channels; 64x64x6, replay 12.7 GB): twice the horizontal resolution
#   dagger_sac:S     the dagger job (policy on the state) labelled by the sac agent of runs/stack/sac-s0
#                    (--agent.teacher runs/stack/sac-s0; run sac:0 first, in this call or an earlier one
#                    on the same machine; TEACHER=FOLDER names another, e.g. runs/stack/sac_no_ln-s0)
#   dagger_pixels_sac:S the dagger_pixels job labelled by that sac agent (--agent.teacher, as dagger_sac)
#   dagger_pixels32_sac:S the dagger_pixels_sac job at 32 updates per vectorised step
#   dagger_pixels_sac_f2:S the dagger_pixels_sac job seeing the last two images (--env.frames 2; replay 12.6 GB)
#   dagger_pixels_sac_f3:S the same with the last three (--env.frames 3; replay 18.9 GB)
#   dagger_pixels_sac_ss:S the dagger_pixels_sac job with the spatial-softmax encoder (--agent.encoder
#                    spatial_softmax; its update of 512 images costs 2.5x the default's on a CPU, so give it more time)
#   dagger_pixels_sac_aux:S the dagger_pixels_sac job whose encoder also regresses the state (--agent.state_loss 1)
#   dagger_pixels_sac_ss_aux:S the dagger_pixels_sac_ss job with that auxiliary loss (--agent.state_loss 1)
#   dagger_pixels_sac_q:S the dagger_pixels_sac job climbing the teacher's critic too (--agent.q_weight 2.5)
#   dagger_pixels_sac_f2_q:S the dagger_pixels_sac_f2 job climbing the teacher's critic too (--agent.q_weight 2.5)
#   dagger_pixels_sac_f2_q10:S the same with four times that weight (--agent.q_weight 10)
#   slac_n64:S       SLAC on the two cameras (--env stack_pixels --agent slac --preset gpu, triplet 1) at 64
#                    envs with 8 updates per vectorised step, an eighth of the preset's updates per env step,
#                    64k env steps of random actions, then 10k model pre-training steps, the sac preset's
#                    curriculum starts, 2.05M env steps, an evaluation of 20 episodes every 64k; its replay
#                    keeps the last 4,000 steps of each env (256k frames, 3.2 GB)
#   slac:S           the SLAC gpu preset on the two cameras (--env stack_pixels --agent slac --preset gpu:
#                    128 envs, 8 updates per vectorised step, the rest as slac_n64)
#   slac_n3:S        the slac job with 3-step TD targets for the critics (--agent.n_step 3), as the sac preset
#   slac_demos:S     the slac job with demonstrations instead of the curriculum, as sac_demos: 7 of the 128
#                    envs (5.5 %) act with the scripted oracle, which reads the state (--train.demo_envs 7
#                    --env.include_state true --env.held 0 --env.pregrasp 0 --env.above 0); SLAC reads only
#                    the pixels, and evaluation uses the agent alone
#   slac_demos_cmw:S the slac_demos job whose model also descends the critics' TD loss
#                    (--agent.critic_model_weight 1000), so its encoder learns what the values need
# With LABELLERS=1 set, acting-only copies of the sac runs (lab/labellers.py) come back in
# OUT_DIR/labellers.tar.gz: extracted into runs/ here and carried (carry: ["runs/labellers"]) they label
# the dagger_specialists* jobs on a fresh machine, SPECIALISTS naming runs/labellers/FOLDER.
# With SEQUENTIAL=1 set, the jobs run one after another, each alone on the GPU with its own BUDGET_S
# (the SAC preset makes 43k env-steps/s alone on an H100, about 12k each with three runs sharing it).
# With EVAL_EPISODES=N set, each run's last checkpoint is then evaluated on triplets 1-5, or on those of
# EVAL_TRIPLETS ("4 5") (jaxrl-stack eval --run-dir D --env.triplet K --episodes N --json; a sweep's
# folder evaluates its seeds in one program), one JSON line per seed and triplet in OUT_DIR/evals.jsonl,
# the input of experiments/stack_table.py --evals (an every-triplet run's evaluation with EVAL_TRIPLETS=0
# reports each triplet's success and return in one program, over the episodes that drew it, and stands for
# EVAL_EPISODES / 5 a triplet there). The evaluations, one per job
# and triplet, run at once; 11 of
# them (50 episodes each) took 84 s together on an H200, 15 (three seeds' folders each) about 250 s on
# an H100, 5 of a wide sweep about 200 s and 10 single-seed ones more than 190 s on an H200, so leave
# BUDGET_S 250 s short of the call's limit, or evaluate in a call of its own. TD-MPC plans in every evaluation
# step: 15 of its evaluations at once (3 seeds, 50 episodes each) finished only 3 in 380 s on an H100, so
# evaluate TD-MPC runs a few at a time.
# BUDGET_S counts from just after a run's imports, and saving its state (3.5 GB for a wide sweep) comes
# after it: a wide sweep given 540 s in a 585 s call was cut off before it had saved anything, so leave
# at least 60 s of the call for those and the archive.
# Each run stops at its last evaluation within BUDGET_S and saves its full state (state.npz, with the
# replay) in runs/stack/JOB-sSEED. A job whose folder already has a state.npz resumes from it, so a
# later call on the same warm machine continues the run; one whose run finished there is not trained
# again. The run folders come back in OUT_DIR/runs.tar.gz without state.npz (and without checkpoints
# unless CHECKPOINTS=1 is set); the logs in
# OUT_DIR/logs.tar.gz.
set -u
out=$1 budget=$2; shift 2
jobs=("$@")
runs=runs/stack
mkdir -p "$out" "$runs"
export PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=$runs/xla_cache
share=${#jobs[@]}; if [ -n "${SEQUENTIAL:-}" ]; then share=1; fi
export XLA_PYTHON_CLIENT_MEM_FRACTION=$(python3 -c "print(round(0.9 / $share, 3))")
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/device.txt"
demos=(--train.demo_envs 52 --env.held 0 --env.pregrasp 0 --env.above 0)  # the sac preset before its curriculum
tdmpc_wide=(--env stack --agent tdmpc --preset gpu --agent.plan_explore false --train.num_envs 1024
            --train.updates_per_step 16 --agent.batch_size 2048 --train.warmup_steps 102400
            --train.total_steps 6144000 --train.eval_every 256000)  # the tdmpc_* jobs but their starts
curriculum=(--train.demo_envs 0 --env.held 0.2 --env.pregrasp 0.2 --env.above 0.2)  # the sac preset's starts
sac=(--env stack --agent sac --preset gpu)  # the sac job
sac0=("${sac[@]}" --agent.constant_obs_std 0)  # the sac preset before it held features
specialists=${SPECIALISTS:-$(printf "$runs/sac_triplet%s-s0," 1 2 3 4 5 | sed 's/,$//')}  # dagger_specialists'
teacher=${TEACHER:-$runs/sac-s0}  # the sac run folder that labels the dagger_*sac jobs' states
tops=()  # the run folders (one per job, a sweep's holding its seeds'), evaluated and brought back
pack() {  # what the runs left, in few files: evaluations, labellers, run folders, logs
  trap - TERM INT
  for f in "$out"/eval-*-[0-9].json; do [ -f "$f" ] && cat "$f" >> "$out/evals.jsonl" && rm "$f"; done
  if [ -n "${LABELLERS:-}" ]; then  # acting-only copies of the sac runs (lab/labellers.py), 2.1 MB for a wide one
    sacs=(); for f in "${tops[@]}"; do [ -d "$runs/$f/checkpoint" ] && grep -q '"agent": "sac"' "$runs/$f/config.json" && sacs+=("$runs/$f"); done
    [ ${#sacs[@]} -gt 0 ] && python3 lab/labellers.py "$runs/labellers" "${sacs[@]}" > /dev/null \
      && tar -C "$runs" -czf "$out/labellers.tar.gz" labellers
  fi
  # One archive of every run folder (replay excluded; checkpoints only with CHECKPOINTS=1, as a wide sweep's
  # are 53 MB a seed) and the logs.
  du -sh "$runs"/*/* | sort -h | tail -n 8
  skip=(--exclude state.npz); [ -z "${CHECKPOINTS:-}" ] && skip+=(--exclude checkpoint)
  tar -C "$runs" "${skip[@]}" -czf "$out/runs.tar.gz" "${tops[@]}" 2>/dev/null
  split -b 15M "$out/runs.tar.gz" "$out/runs.tar.gz.part-" && rm "$out/runs.tar.gz"  # files come back up to 16 MiB each
  tar -C "$out" -czf "$out/logs.tar.gz" --remove-files $(cd "$out" && ls *.log)
}
# Stopped from outside (the call's timeout sends TERM), the script still packs what is there; runs still
# going keep going and are not in the archive's last state.
trap 'echo "stopped: packing what there is" >&2; pack; exit 143' TERM INT
for job in "${jobs[@]}"; do
  name=${job%%:*} seed=${job##*:} count=0
  if [[ $seed == *x* ]]; then count=${seed##*x} seed=${seed%%x*}; fi
  tag=${job##*:} command=train seeds=()
  tops+=("$name-s$tag")
  if [ "$count" -gt 0 ]; then command=sweep seeds=(--seeds "$count"); fi
  case $name in
    sac) args=("${sac[@]}") ;;
    sac_curriculum3) args=("${sac0[@]}") ;;
    sac_curriculum) args=("${sac0[@]}" --env.above 0) ;;
    sac_all) args=("${sac0[@]}" --env.triplet 0) ;;
    sac_all_held) args=("${sac[@]}" --env.triplet 0) ;;
    sac_all_held_no_ln) args=("${sac[@]}" --env.triplet 0 --agent.critic_layer_norm false) ;;
    sac_all_wide) args=("${sac0[@]}" --env.triplet 0 --agent.hidden 512,512,512
                        --agent.critic_hidden 1024,1024,512) ;;
    sac_all_wide_w45) args=("${sac0[@]}" --env.triplet 0 --agent.hidden 512,512,512
                            --agent.critic_hidden 1024,1024,512 --env.triplet_weights 1,0.5,1,1.5,2) ;;
    sac_all_wide_no_ln) args=("${sac0[@]}" --env.triplet 0 --agent.hidden 512,512,512
                              --agent.critic_hidden 1024,1024,512 --agent.critic_layer_norm false) ;;
    sac_all_wide_no_ln_fallen) args=("${sac0[@]}" --env.triplet 0 --agent.hidden 512,512,512
                                     --agent.critic_hidden 1024,1024,512 --agent.critic_layer_norm false --env.fallen 0.1) ;;
    sac_triplet[1-5]) args=("${sac0[@]}" --env.triplet "${name#sac_triplet}") ;;
    sac_triplet[1-5]_no_ln) args=("${sac0[@]}" --env.triplet "${name:11:1}" --agent.critic_layer_norm false) ;;
    sac_all_utd16) args=("${sac0[@]}" --env.triplet 0 --train.updates_per_step 16) ;;
    sac_demos) args=("${sac0[@]}" "${demos[@]}") ;;
    sac_demos_triplet0) args=("${sac0[@]}" "${demos[@]}" --env.triplet 0) ;;
    sac_all_demos) args=("${sac0[@]}" --env.triplet 0 --train.demo_envs 52) ;;
    sac_nstep1) args=("${sac0[@]}" --agent.n_step 1) ;;
    sac_no_ln) args=("${sac0[@]}" --agent.critic_layer_norm false) ;;
    sac_no_sizes) args=("${sac0[@]}" --agent.ignore_obs 51,52,53,54,55,56,57,58,59) ;;
    sac_const) args=("${sac[@]}" --agent.constant_obs_std 0.01) ;;
    sac_stacked) args=("${sac0[@]}" --agent.critic_stacked true) ;;
    tdmpc) args=(--env stack --agent tdmpc --preset gpu) ;;
    tdmpc_prior) args=("${tdmpc_wide[@]}" --train.demo_envs 52) ;;
    tdmpc_curriculum) args=("${tdmpc_wide[@]}" "${curriculum[@]}") ;;
    tdmpc_curriculum_norm) args=("${tdmpc_wide[@]}" "${curriculum[@]}" --agent.obs_norm true) ;;
    tdmpc_curriculum_n3) args=("${tdmpc_wide[@]}" "${curriculum[@]}" --agent.n_step 3
                          --train.eval_sampled true) ;;
    dagger) args=(--env stack --agent dagger --preset gpu) ;;
    dagger_specialists) args=(--env stack --agent dagger --preset gpu --env.triplet 0 --train.demo_envs 0
                              --agent.hidden 512,512,512 --agent.triplet_teachers "$specialists") ;;
    dagger_specialist5) args=(--env stack --agent dagger --preset gpu --env.triplet 5 --train.demo_envs 0
                              --agent.hidden 512,512,512 --agent.teacher "$runs/sac_triplet5-s0") ;;
    dagger_specialists_big) args=(--env stack --agent dagger --preset gpu --env.triplet 0 --train.demo_envs 0
                                  --agent.hidden 1024,1024,1024 --train.updates_per_step 16
                                  --agent.lr_decay_updates 30000 --agent.triplet_teachers "$specialists") ;;
    dagger_specialists_wide) args=(--env stack --agent dagger --preset gpu --env.triplet 0 --train.demo_envs 0
                                   --agent.hidden 1024,1024,1024 --train.updates_per_step 16
                                   --train.total_steps 4096000 --agent.triplet_teachers "$specialists") ;;
    dagger_pixels) args=(--env stack_pixels --agent dagger --preset gpu) ;;
    dagger_pixels4) args=(--env stack_pixels --agent dagger --preset gpu --train.updates_per_step 4) ;;
    dagger_pixels32) args=(--env stack_pixels --agent dagger --preset gpu --train.updates_per_step 32) ;;
    dagger_pixels_channels) args=(--env stack_pixels --agent dagger --preset gpu --env.view channels) ;;
    dagger_sac) args=(--env stack --agent dagger --preset gpu --agent.teacher "$teacher") ;;
    dagger_pixels_sac) args=(--env stack_pixels --agent dagger --preset gpu --agent.teacher "$teacher") ;;
    dagger_pixels32_sac) args=(--env stack_pixels --agent dagger --preset gpu --agent.teacher "$teacher"
                               --train.updates_per_step 32) ;;
    dagger_pixels_sac_f2) args=(--env stack_pixels --agent dagger --preset gpu --agent.teacher "$teacher"
                                --env.frames 2) ;;
    dagger_pixels_sac_f3) args=(--env stack_pixels --agent dagger --preset gpu --agent.teacher "$teacher"
                                --env.frames 3) ;;
    dagger_pixels_sac_ss) args=(--env stack_pixels --agent dagger --preset gpu --agent.teacher "$teacher"
                                --agent.encoder spatial_softmax) ;;
    dagger_pixels_sac_aux) args=(--env stack_pixels --agent dagger --preset gpu --agent.teacher "$teacher"
                                 --agent.state_loss 1) ;;
    dagger_pixels_sac_ss_aux) args=(--env stack_pixels --agent dagger --preset gpu --agent.teacher "$teacher"
                                    --agent.encoder spatial_softmax --agent.state_loss 1) ;;
    dagger_pixels_sac_q) args=(--env stack_pixels --agent dagger --preset gpu --agent.teacher "$teacher"
                               --agent.q_weight 2.5) ;;
    dagger_pixels_sac_f2_q) args=(--env stack_pixels --agent dagger --preset gpu --agent.teacher "$teacher"
                                  --env.frames 2 --agent.q_weight 2.5) ;;
    dagger_pixels_sac_f2_q10) args=(--env stack_pixels --agent dagger --preset gpu --agent.teacher "$teacher"
                                    --env.frames 2 --agent.q_weight 10) ;;
    slac) args=(--env stack_pixels --agent slac --preset gpu) ;;
    slac_n3) args=(--env stack_pixels --agent slac --preset gpu --agent.n_step 3) ;;
    slac_demos) args=(--env stack_pixels --agent slac --preset gpu --train.demo_envs 7 --env.include_state true
                      --env.held 0 --env.pregrasp 0 --env.above 0) ;;
    slac_demos_cmw) args=(--env stack_pixels --agent slac --preset gpu --train.demo_envs 7 --env.include_state true
                          --env.held 0 --env.pregrasp 0 --env.above 0 --agent.critic_model_weight 1000) ;;
    slac_n64) args=(--env stack_pixels --agent slac --preset gpu --env.triplet 1 --train.num_envs 64
                    --train.updates_per_step 8 --train.capacity_per_env 4000 --train.warmup_steps 64000
                    --agent.pretrain_steps 10000 --train.total_steps 2048000 --train.eval_every 64000
                    --train.eval_episodes 20 "${curriculum[@]}") ;;
    *) echo "unknown job $name: $(sed -n 's/^    \([^) ]*\)) args=.*/\1/p' "$0" | paste -sd, - | sed 's/,/, /g')"; exit 2 ;;
  esac
  d=$runs/$name-s$tag log=$out/$name-s$tag.log
  if [ -f "$d/final.json" ] && [ ! -f "$d/state.npz" ]; then  # finished in an earlier call: only evaluated again
    echo "$d finished in an earlier call" > "$log"; continue
  fi
  if [ -f "$d/state.npz" ]; then
    command=train start=(--resume "$d")
  else
    start=("${args[@]}" "${seeds[@]}" --seed "$seed" --run-dir "$d" --overwrite)
  fi
  ( t0=$(date +%s); timeout -k 30 $((budget + 40)) python3 -m jaxrl_stack.cli $command "${start[@]}" \
      --no-progress --time-limit "$budget" > "$log" 2>&1
    echo "rc $? wall_s $(( $(date +%s) - t0 ))" >> "$log" ) &
  if [ -n "${SEQUENTIAL:-}" ]; then wait; fi
done
[ -z "${SEQUENTIAL:-}" ] && { sleep 150 & wait $!; } && nvidia-smi --query-gpu=memory.used,utilization.gpu --format=csv | tee -a "$out/device.txt"
wait
for job in "${jobs[@]}"; do
  echo "== $job"; tail -n 3 "$out/${job%%:*}-s${job##*:}.log"
done
if [ -n "${EVAL_EPISODES:-}" ]; then  # every run on every triplet, all at once, each taking GPU memory as needed
  for f in "${tops[@]}"; do
    e=$out/eval-$f
    for k in ${EVAL_TRIPLETS:-1 2 3 4 5}; do
      XLA_PYTHON_CLIENT_PREALLOCATE=false python3 -m jaxrl_stack.cli eval --run-dir "$runs/$f" --env.triplet $k \
        --episodes "$EVAL_EPISODES" --json 2>>"$e.log" | grep '^{' > "$e-$k.json" &
    done
  done
  wait
fi
pack
# A call brings back at most 8 files of 64 MiB together: the first pieces of a larger archive come
# back, and tar extracts the folders they hold whole.
