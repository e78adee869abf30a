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
import numpy as np

from jaxrl_stack import replay as rb
from jaxrl_stack.config import parse_overrides, resolve
from jaxrl_stack.loggers import Callback
from jaxrl_stack.train import Runner


# Published SLAC (decoder variance 0.1, action repeat 4), mean eval return of 10 seeds at these environment
# steps, from the SLAC repository's data/slac/dm_control_cheetah_run_slac.csv.
REFERENCE = {"cheetah_run_pixels": {100_000: 413.5, 500_000: 707.0}}


def _floats(metrics) -> dict:
    return {k: round(float(np.asarray(v)), 5) for k, v in jax.device_get(metrics).items()}


def _emit(row):
    print(json.dumps(row), flush=True)


class Curve(Callback):
    """Prints the pre-training and each evaluation as JSON lines, and stops the run before the chunk
    that, estimated from the last ones, would pass the budget."""

    def __init__(self, base, start, budget_s, runner):
        self.base, self.start, self.budget_s = base, start, budget_s
        self.updates_per_chunk = runner.program.steps_per_chunk * runner.config.train.updates_per_step
        self.pretrain_steps = runner.config.agent_config.pretrain_steps
        self.curve, self.chunk_times, self.update_s, self.stop = [], [], 0.0, "total_steps reached"

    def on_pretrain(self, runner, env_steps, metrics):
        self.pending_pretrain = (env_steps, metrics)

    def on_evaluation(self, runner, ev):
        if ev.pretrain_s:
            # A full update costs about 2.5 model updates (133 vs 56 GFLOP at the paper's sizes).
            self.update_s = 2.5 * ev.pretrain_s / max(self.pretrain_steps, 1)
            _emit(dict(self.base, phase="pretrain", env_steps=ev.env_steps, pretrain_s=round(ev.pretrain_s, 1),
                       model_steps_per_s=round(self.pretrain_steps / ev.pretrain_s, 1),
                       **_floats(self.pending_pretrain[1])))
        m = _floats(ev.metrics)
        row = dict(self.base, phase="train", env_steps=ev.env_steps, wall_s=round(time.perf_counter() - self.start, 1),
                   chunk_s=round(ev.chunk_s, 2), eval_s=round(ev.eval_s, 2),
                   env_sps=round(runner.env_steps_per_chunk / ev.chunk_s, 1), **m)
        _emit(row)
        self.curve.append(row)
        updating = m.get("updates", 0) > 0
        self.chunk_times = self.chunk_times + [ev.chunk_s + ev.eval_s] if updating else [ev.chunk_s + ev.eval_s]
        # The next chunk costs like the last ones that ran updates; after warm-up, estimate its updates.
        elapsed = time.perf_counter() - self.start
        estimate = max(self.chunk_times[-2:]) + (0.0 if updating else self.updates_per_chunk * self.update_s)
        if elapsed + 1.2 * estimate > self.budget_s:
            self.stop = f"budget: {elapsed:.0f}s used of {self.budget_s:.0f}s, next chunk estimated {estimate:.0f}s"
            return True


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
    runner = Runner(run)
    device = jax.devices()[0].device_kind
    base = dict(env=args.env, device=device, seed=args.seed)

    t = time.perf_counter()
    carry = jax.block_until_ready(runner.init())
    runner.compile(carry)
    _emit(dict(base, phase="setup", compile_s=round(time.perf_counter() - t, 1),
               replay_bytes=rb.nbytes(carry.replay), replay_rows=rb.capacity(carry.replay) * run.train.num_envs,
               num_envs=run.train.num_envs, updates_per_step=run.train.updates_per_step,
               action_repeat=runner.spec.action_repeat, pretrain_steps=run.agent_config.pretrain_steps,
               warmup_steps=run.train.warmup_steps, env_steps_per_chunk=runner.env_steps_per_chunk,
               agent_config=dataclasses.asdict(run.agent_config)))

    curve = Curve(base, start, args.budget_s, runner)
    outcome = runner.run(carry, [curve], log=lambda m: None)
    rows, env_steps = curve.curve, outcome.env_steps
    at = {}  # milestone -> [env steps of the nearest evaluation, its return]
    for milestone in args.milestones:
        if rows and rows[-1]["env_steps"] >= 0.98 * milestone:
            near = min(rows, key=lambda r: abs(r["env_steps"] - milestone))
            at[str(milestone)] = [near["env_steps"], near["eval_return"]]
    training = [r for r in rows if r.get("updates", 0) > 0]
    summary = dict(base, phase="summary", env_steps=env_steps, stop=curve.stop,
                   wall_s=round(time.perf_counter() - start, 1), eval_return_at=at,
                   published_at={str(k): v for k, v in REFERENCE.get(args.env, {}).items()},
                   final_eval_return=rows[-1]["eval_return"] if rows else None,
                   train_env_sps=round(float(np.median([r["env_sps"] for r in training])), 1) if training else None,
                   curve=[[r["env_steps"], r["eval_return"]] for r in rows])
    try:
        summary["peak_bytes"] = (jax.devices()[0].memory_stats() or {}).get("peak_bytes_in_use")
    except Exception:
        pass
    _emit(summary)


if __name__ == "__main__":
    main()
