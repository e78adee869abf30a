"""Throughput of the fused training program next to the raw env with random actions.

For each --num-envs value, in one process: (1) env-steps/s of `envs.batch_step(env)`
(the batched step the loop uses) under `lax.scan` with uniform random actions; (2) env-steps/s of the full training chunk
(act -> step -> replay add -> K updates) with updates running every step. Prints one
JSON line per setting; the ratio train/env is the number to compare across machines. Each --variant
KEY=VALUE[,KEY=VALUE] adds a row for the training program with those options too, timed in the same
process against the same env rate. --seeds 1 3 also times each setting as a vmapped sweep of 3 seeds
(one program, as `jaxrl-stack sweep --seeds 3` runs it): its `train_sps` counts the env steps of every
seed, next to the one seed's. --kernel-grad xla patches times each training program with each way of
differentiating the conv kernels (networks.kernel_grad; default: auto only).

    python experiments/bench_loop.py --env cheetah_run --agent sac --num-envs 128 1024 \
        --agent.batch_size 512 --train.updates_per_step 8 --variant train.sample_together=true
    python experiments/bench_loop.py --env stack --agent sac --preset gpu --steps 20 --seeds 1 3
    python experiments/bench_loop.py --env stack_pixels --agent dagger --preset cpu --steps 20 \
        --kernel-grad xla patches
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

import envs
from jaxrl_stack import agents, networks
from jaxrl_stack.config import ConfigError, parse_overrides, resolve
from jaxrl_stack.train import Runner
from timing import training_chunks


def env_rate(env, num_envs, steps, repeats=3):
    spec = envs.spec(env)

    @jax.jit
    def run(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (num_envs, spec.action_size), minval=-1, maxval=1)
            return envs.batch_step(env)(s, a), None
        state, _ = jax.lax.scan(body, state, jax.random.split(key, steps))
        return state

    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), num_envs))
    state = jax.block_until_ready(run(state, jax.random.PRNGKey(1)))
    best = float("inf")
    for r in range(repeats):
        t = time.perf_counter()
        state = jax.block_until_ready(run(state, jax.random.PRNGKey(r + 2)))
        best = min(best, time.perf_counter() - t)
    return num_envs * steps * spec.action_repeat / best


def timed_runner(run_cfg, steps, seeds=1) -> Runner:
    """The training program of run_cfg in chunks of `steps` vectorised steps, the first of them all
    warm-up, so later chunks run updates on every step; a vmapped sweep for seeds > 1. Built, not
    compiled: a bad setting raises ConfigError here."""
    spec = envs.spec(envs.make(run_cfg.env, **run_cfg.env_options))
    per_iter = run_cfg.train.num_envs * spec.action_repeat
    cfg = dataclasses.replace(run_cfg.train, eval_every=steps * per_iter, warmup_steps=steps * per_iter,
                              total_steps=10 * steps * per_iter)
    return Runner(dataclasses.replace(run_cfg, train=cfg), seeds=seeds if seeds > 1 else 0)


def train_rate(runner: Runner, repeats=2):
    cfg = runner.config.train
    seeds = max(runner.seeds, 1)  # a sweep's chunk steps every seed
    per_iter = runner.program.env_steps_per_iteration * seeds
    carry, m, best, compile_and_warm = training_chunks(runner, repeats)
    mem = None
    try:
        stats = jax.devices()[0].memory_stats() or {}
        mem = stats.get("peak_bytes_in_use")
    except Exception:
        pass
    return dict(train_sps=runner.program.steps_per_chunk * per_iter / best, first_chunk_s=compile_and_warm,
                updates_per_s=runner.program.steps_per_chunk * cfg.updates_per_step * seeds / best,
                peak_bytes=mem, updates=float(jax.numpy.mean(m["updates"])))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="cartpole_swingup")
    p.add_argument("--agent", default="sac")
    p.add_argument("--num-envs", type=int, nargs="+", default=None,
                   help="env counts to time (default: the preset's train.num_envs)")
    p.add_argument("--steps", type=int, default=50, help="vectorised steps per timed chunk")
    p.add_argument("--preset", default="cpu")
    p.add_argument("--seeds", type=int, nargs="+", default=[1],
                   help="seed counts to time each setting at, as one vmapped sweep (default 1)")
    p.add_argument("--env-only", action="store_true")
    p.add_argument("--variant", action="append", default=[], metavar="KEY=VALUE[,KEY=VALUE]",
                   help="also time the training program with these options (repeatable)")
    p.add_argument("--kernel-grad", nargs="+", default=["auto"], choices=networks.KERNEL_GRADS,
                   help="networks.kernel_grad modes to time each training program with (default auto)")
    args, rest = p.parse_known_args()
    overrides = parse_overrides(rest)
    for v in args.variant:
        if any("=" not in kv for kv in v.split(",")):
            p.error(f"--variant {v!r} must be KEY=VALUE[,KEY=VALUE], for example train.sample_together=true")
    if any(k < 1 for k in args.seeds):
        p.error(f"--seeds {' '.join(map(str, args.seeds))}: every seed count must be >= 1")
    variants = [{}] + [dict(kv.split("=", 1) for kv in v.split(",")) for v in args.variant]
    if args.env_only:
        variants = [{}]
    try:  # every setting resolved and its program built before anything compiles
        if args.num_envs is None:
            args.num_envs = [resolve(args.env, args.agent, 0, overrides, profile=args.preset).train.num_envs]
        runs = {n: [resolve(args.env, args.agent, 0, dict(overrides, **{"train.num_envs": n}, **variant),
                            profile=args.preset) for variant in variants] for n in args.num_envs}
        # One program per kernel-grad mode: the mode is read when a program is traced.
        runners = {n: [[{g: timed_runner(run, args.steps, k) for g in args.kernel_grad} for k in args.seeds]
                       for run in rs] for n, rs in runs.items()} if not args.env_only else {}
    except ConfigError as e:
        raise SystemExit(f"error: {e}") from None
    for n in args.num_envs:
        env = envs.make(runs[n][0].env, **runs[n][0].env_options)
        env_sps = env_rate(env, n, args.steps)
        for i, (variant, run) in enumerate(zip(variants, runs[n])):
            for j, seeds in enumerate(args.seeds if not args.env_only else [1]):
                for grad in args.kernel_grad if not args.env_only else ["auto"]:
                    row = dict(env=args.env, agent=args.agent, num_envs=n, device=jax.devices()[0].device_kind,
                               updates_per_step=run.train.updates_per_step,
                               batch_size=agents.get(args.agent).batch_size(run.agent_config), variant=variant,
                               seeds=seeds, kernel_grad=grad, env_sps=env_sps)
                    if not args.env_only:
                        networks.kernel_grad = grad
                        row.update(train_rate(runners[n][i][j][grad]))
                        row["train_over_env"] = row["train_sps"] / row["env_sps"]
                        row["train_sps_per_seed"] = row["train_sps"] / seeds
                    print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
