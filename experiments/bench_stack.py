"""Control steps per second of the wrapped `stack` env under random actions.

One JSON line per env count, e.g.
    python experiments/bench_stack.py --num-envs 32
    python experiments/bench_stack.py --num-envs 1024 4096 --steps 200
Steps are vmapped over envs and scanned over time inside one jit; the first
call (compile) is excluded from the timing. Auto-reset is included (episodes
of `--episode-steps`), as in training.
"""
from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

import envs


def bench(num_envs: int, steps: int, triplet: int, episode_steps: int, repeats: int) -> dict:
    env = envs.make("stack", triplet=triplet, episode_steps=episode_steps)

    @jax.jit
    def run(state, key):
        def body(carry, _):
            s, k = carry
            k, ka = jax.random.split(k)
            a = jax.random.uniform(ka, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
            s = envs.batch_step(env)(s, a)
            return (s, k), s.reward.mean()
        (state, key), rewards = jax.lax.scan(body, (state, key), None, length=steps)
        return state, key, rewards.mean()

    key = jax.random.PRNGKey(0)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(key, num_envs))
    t0 = time.perf_counter()
    state, key, r = jax.block_until_ready(run(state, key))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        state, key, r = jax.block_until_ready(run(state, key))
        times.append(time.perf_counter() - t0)
    best = min(times)
    return {
        "env": "stack", "triplet": triplet, "num_envs": num_envs, "steps": steps,
        "control_steps_per_s": round(num_envs * steps / best, 1),
        "seconds": round(best, 3), "first_call_s": round(compile_s, 1),
        "device": str(jax.devices()[0].platform), "device_kind": jax.devices()[0].device_kind,
        "jax": jax.__version__, "mean_reward": float(r),
    }


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[32], help="env counts to measure")
    p.add_argument("--steps", type=int, default=100, help="control steps per timed call")
    p.add_argument("--repeats", type=int, default=2, help="timed calls per setting (best is reported)")
    p.add_argument("--triplet", type=int, default=1, help="triplet 1..5")
    p.add_argument("--episode-steps", type=int, default=400, help="episode length (auto-reset)")
    args = p.parse_args()
    for n in args.num_envs:
        print(json.dumps(bench(n, args.steps, args.triplet, args.episode_steps, args.repeats)), flush=True)


if __name__ == "__main__":
    main()
