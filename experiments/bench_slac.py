"""SLAC learning curves under a wall-clock budget: one JSON line per evaluation.

Runs the compiled training program chunk by chunk (warm-up, model pre-training,
then one model and one actor-critic update per agent step with the GPU preset),
evaluates after every chunk and stops before the budget runs out. Lines:

    {"phase": "setup", ...}      replay bytes, compile times
    {"phase": "pretrain", ...}   model pre-training time and final model metrics
    {"phase": "train", ...}      env_steps, eval_return, episode_return, env_sps (that chunk), losses
    {"phase": "summary", ...}    eval returns at the --milestones, env-steps/s, why it stopped

    python experiments/bench_slac.py --env cheetah_run_pixels --budget-s 420 --pretrain-steps 20000
    python experiments/bench_slac.py --env stack_pixels --env.triplet 1 --budget-s 300 --pretrain-steps 10000

Any --agent.NAME / --env.NAME / --train.NAME override of the CLI works here too.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import jax
import jax.numpy as jnp
import numpy as np

from jaxrl_stack import replay as rb
from jaxrl_stack.config import parse_overrides, resolve
from jaxrl_stack.train import build, compile_side_by_side


# Published SLAC (decoder variance 0.1, action repeat 4), mean eval return of 10 seeds at these environment
# steps, from the SLAC repository's data/slac/dm_control_cheetah_run_slac.csv.
REFERENCE = {"cheetah_run_pixels": {100_000: 413.5, 500_000: 707.0}}


def _floats(metrics) -> dict:
    return {k: round(float(np.asarray(v)), 5) for k, v in jax.device_get(metrics).items()}


def _emit(row):
    print(json.dumps(row), flush=True)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="cheetah_run_pixels")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--preset", default="gpu")
    p.add_argument("--budget-s", type=float, default=600.0, help="wall-clock budget for the whole script")
    p.add_argument("--pretrain-steps", type=int, default=None, help="model pre-training steps (preset: 100k)")
    p.add_argument("--total-steps", type=int, default=None, help="environment steps to aim for")
    p.add_argument("--milestones", type=int, nargs="*", default=[100_000, 500_000],
                   help="environment steps at which the summary reports the eval return")
    args, rest = p.parse_known_args()
    start = time.perf_counter()
    overrides = parse_overrides(rest)
    if args.pretrain_steps is not None:
        overrides["agent.pretrain_steps"] = args.pretrain_steps
    if args.total_steps is not None:
        overrides["train.total_steps"] = args.total_steps
    run = resolve(args.env, "slac", args.seed, overrides, profile=args.preset)
    env, module, spec, program = build(run)
    device = jax.devices()[0].device_kind
    base = dict(env=args.env, device=device, seed=args.seed)

    t = time.perf_counter()
    carry = jax.block_until_ready(jax.jit(program.init)(jax.random.PRNGKey(args.seed)))
    programs = dict(chunk=(jax.jit(program.chunk, donate_argnums=0), (carry,)),
                    evaluate=(jax.jit(program.evaluate), (carry.agent, jax.random.PRNGKey(0))))
    if program.pretrain:
        programs["pretrain"] = (jax.jit(program.pretrain, donate_argnums=0), (carry,))
    compiled = compile_side_by_side(programs)
    chunk, evaluate, pretrain = compiled["chunk"], compiled["evaluate"], compiled.get("pretrain")
    _emit(dict(base, phase="setup", compile_s=round(time.perf_counter() - t, 1),
               replay_bytes=rb.nbytes(carry.replay), replay_rows=rb.capacity(carry.replay) * run.train.num_envs,
               num_envs=run.train.num_envs, updates_per_step=run.train.updates_per_step,
               action_repeat=spec.action_repeat, pretrain_steps=run.agent_config.pretrain_steps,
               warmup_steps=run.train.warmup_steps, env_steps_per_chunk=program.steps_per_chunk *
               program.env_steps_per_iteration, agent_config=dataclasses.asdict(run.agent_config)))

    warmup_iterations = -(-run.train.warmup_steps // program.env_steps_per_iteration)
    eval_key = jax.random.PRNGKey(args.seed + 10_000)
    curve, chunk_times, stop = [], [], "total_steps reached"
    env_steps, update_s, updating = 0, 0.0, False  # update_s: seconds per update, estimated from pre-training
    updates_per_chunk = program.steps_per_chunk * run.train.updates_per_step
    for i in range(program.num_chunks):
        elapsed = time.perf_counter() - start
        if chunk_times:
            # The next chunk costs like the last ones that ran updates; after warm-up, estimate its updates.
            estimate = max(chunk_times[-2:]) + (0.0 if updating else updates_per_chunk * update_s)
            if elapsed + 1.2 * estimate > args.budget_s:
                stop = f"budget: {elapsed:.0f}s used of {args.budget_s:.0f}s, next chunk estimated {estimate:.0f}s"
                break
        t = time.perf_counter()
        carry, metrics = chunk(carry)
        jax.block_until_ready(carry)
        chunk_s = time.perf_counter() - t
        iteration = program.steps_per_chunk * (i + 1)
        env_steps = iteration * program.env_steps_per_iteration
        if pretrain is not None and iteration >= warmup_iterations and not bool(carry.pretrained):
            t = time.perf_counter()
            carry, pre = pretrain(carry)
            jax.block_until_ready(carry)
            pre_s = time.perf_counter() - t
            # A full update costs about 2.5 model updates (133 vs 56 GFLOP at the paper's sizes).
            update_s = 2.5 * pre_s / max(run.agent_config.pretrain_steps, 1)
            _emit(dict(base, phase="pretrain", env_steps=env_steps, pretrain_s=round(pre_s, 1),
                       model_steps_per_s=round(run.agent_config.pretrain_steps / pre_s, 1), **_floats(pre)))
        eval_key, k = jax.random.split(eval_key)
        t = time.perf_counter()
        ev = _floats(evaluate(carry.agent, k))
        eval_s = time.perf_counter() - t
        m = _floats(metrics)
        row = dict(base, phase="train", env_steps=env_steps, wall_s=round(time.perf_counter() - start, 1),
                   chunk_s=round(chunk_s, 2), eval_s=round(eval_s, 2),
                   env_sps=round(program.steps_per_chunk * program.env_steps_per_iteration / chunk_s, 1), **ev, **m)
        _emit(row)
        curve.append(row)
        updating = m.get("updates", 0) > 0
        chunk_times = chunk_times + [chunk_s + eval_s] if updating else [chunk_s + eval_s]

    at = {}  # milestone -> [env steps of the nearest evaluation, its return]
    for milestone in args.milestones:
        if curve and curve[-1]["env_steps"] >= 0.98 * milestone:
            near = min(curve, key=lambda r: abs(r["env_steps"] - milestone))
            at[str(milestone)] = [near["env_steps"], near["eval_return"]]
    training = [r for r in curve if r.get("updates", 0) > 0]
    summary = dict(base, phase="summary", env_steps=env_steps, stop=stop,
                   wall_s=round(time.perf_counter() - start, 1), eval_return_at=at,
                   published_at={str(k): v for k, v in REFERENCE.get(args.env, {}).items()},
                   final_eval_return=curve[-1]["eval_return"] if curve else None,
                   train_env_sps=round(float(np.median([r["env_sps"] for r in training])), 1) if training else None,
                   curve=[[r["env_steps"], r["eval_return"]] for r in curve])
    try:
        summary["peak_bytes"] = (jax.devices()[0].memory_stats() or {}).get("peak_bytes_in_use")
    except Exception:
        pass
    _emit(summary)


if __name__ == "__main__":
    main()
