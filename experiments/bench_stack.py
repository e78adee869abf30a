"""Control steps per second of the wrapped `stack` env under random actions.

One JSON line per (triplet, env count), e.g.
    python experiments/bench_stack.py --num-envs 32
    python experiments/bench_stack.py --num-envs 32 --triplet 1 2 0     # what the mixture (0) costs
    python experiments/bench_stack.py --num-envs 1024 4096 --steps 200
Steps are vmapped over envs and scanned over time inside one jit; the first
call (compile) is excluded from the timing. Auto-reset is included (episodes
of `--episode-steps`), as in training. Several triplets are measured in one
process and their timed calls are interleaved (round robin, best of
`--repeats` each), so that a busy machine slows them alike; `vs_first` is the
rate relative to the first triplet listed, at the same env count.
"""
from __future__ import annotations

import argparse
import json
import time

import jax

import envs


def prepare(num_envs: int, steps: int, triplet: int, episode_steps: int):
    """(run, state, key): `run(state, key)` advances `num_envs` envs by `steps` random-action steps."""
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
    return run, state, key


def bench(num_envs: int, steps: int, triplets, episode_steps: int, repeats: int) -> list[dict]:
    """One result per triplet; the timed calls of the triplets alternate."""
    settings = []
    for t in triplets:
        run, state, key = prepare(num_envs, steps, t, episode_steps)
        start = time.perf_counter()
        state, key, _ = jax.block_until_ready(run(state, key))
        settings.append({"triplet": t, "run": run, "state": state, "key": key, "best": float("inf"),
                         "first_call_s": time.perf_counter() - start, "reward": 0.0})
    for _ in range(repeats):
        for s in settings:
            start = time.perf_counter()
            s["state"], s["key"], r = jax.block_until_ready(s["run"](s["state"], s["key"]))
            s["best"] = min(s["best"], time.perf_counter() - start)
            s["reward"] = float(r)
    first_rate = num_envs * steps / settings[0]["best"]
    return [{
        "env": "stack", "triplet": s["triplet"], "num_envs": num_envs, "steps": steps,
        "control_steps_per_s": round(num_envs * steps / s["best"], 1),
        "vs_first": round(num_envs * steps / s["best"] / first_rate, 3),
        "seconds": round(s["best"], 3), "first_call_s": round(s["first_call_s"], 1),
        "device": str(jax.devices()[0].platform), "device_kind": jax.devices()[0].device_kind,
        "jax": jax.__version__, "mean_reward": s["reward"],
    } for s in settings]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[32], help="env counts to measure")
    p.add_argument("--steps", type=int, default=100, help="control steps per timed call")
    p.add_argument("--repeats", type=int, default=2, help="timed calls per setting (best is reported)")
    p.add_argument("--triplet", type=int, nargs="+", default=[1],
                   help="triplets to measure, 1..5, or 0 (a random triplet per episode)")
    p.add_argument("--episode-steps", type=int, default=400, help="episode length (auto-reset)")
    args = p.parse_args()
    for t in args.triplet:
        try:  # a bad triplet fails here, in one line, before anything compiles
            envs.make("stack", triplet=t)
        except ValueError as e:
            raise SystemExit(f"error: {e}") from None
    for n in args.num_envs:
        for row in bench(n, args.steps, args.triplet, args.episode_steps, args.repeats):
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
