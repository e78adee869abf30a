"""Time SLAC's updates alone at the paper's sizes, for each conv compute type.

    python experiments/bench_slac_update.py [--dtypes float32 bfloat16] [--updates update pretrain_update]
                                            [--steps 50] [--small]

For each update (full: model + actor-critic, `update`; model only, `pretrain_update`) and type:
one jitted `lax.scan` of --steps updates on a fixed random batch (gpu preset: 256 sequences of
9 uint8 64x64x3 frames); one JSON line each with the compile time and ms per update (best of
--repeats runs, after one warm-up run). --small takes the cpu preset's shrunk model and 32x32
images, for a quick check on a CPU.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import jax
import jax.numpy as jnp
import numpy as np

from envs.core import EnvSpec
from jaxrl_stack.agents import slac
from jaxrl_stack.config import resolve


def batch_for(cfg: slac.Config, size: int, action_size: int, rng):
    length, b = slac.sequence_length(cfg), cfg.batch_size
    return dict(obs=dict(pixels=jnp.asarray(rng.integers(0, 256, (length, b, size, size, 3), dtype=np.uint8))),
                action=jnp.asarray(rng.uniform(-1, 1, (length, b, action_size)), jnp.float32),
                reward=jnp.asarray(rng.uniform(0, 1, (length, b)), jnp.float32),
                terminal=jnp.zeros((length, b), jnp.float32), mask=jnp.ones((length, b), jnp.float32))


def timed(fn, state, batch, key, steps, repeats):
    def run(state, key):
        def body(s, k):
            s, m = fn(s, batch, k)
            return s, m["model_loss"]
        return jax.lax.scan(body, state, jax.random.split(key, steps))

    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(state, key).compile()
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats + 1):  # the first run warms up
        t0 = time.perf_counter()
        out = compiled(state, key)
        float(out[1][-1])
        best = min(best, time.perf_counter() - t0)
    return compile_s, 1e3 * best / steps, float(out[1][-1])


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--dtypes", nargs="+", default=list(slac.CONV_DTYPES), choices=list(slac.CONV_DTYPES))
    p.add_argument("--updates", nargs="+", default=["update", "pretrain_update"],
                   choices=["update", "pretrain_update"])
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--small", action="store_true", help="shrunk model and 32x32 images")
    args = p.parse_args()
    size, action_size = (32, 6) if args.small else (64, 6)
    profile = "cpu" if args.small else "gpu"  # the presets' agent sizes: shrunk, or the paper's
    spec = EnvSpec(obs={"pixels": jax.ShapeDtypeStruct((size, size, 3), jnp.uint8)}, action_size=action_size,
                   episode_length=250, action_repeat=4)
    for name in args.updates:  # each update for every type before the next update
        for dtype in args.dtypes:
            cfg = resolve("cheetah_run_pixels", "slac", overrides={"agent.conv_dtype": dtype},
                          profile=profile).agent_config
            state = slac.init(jax.random.PRNGKey(0), spec, cfg)
            batch = batch_for(cfg, size, action_size, np.random.default_rng(0))
            c, ms, loss = timed(getattr(slac, name), state, batch, jax.random.PRNGKey(1), args.steps, args.repeats)
            print(json.dumps(dict(device=jax.devices()[0].device_kind, conv_dtype=dtype, update=name, image=size,
                                  steps=args.steps, compile_s=round(c, 1), ms=round(ms, 3), last_model_loss=loss)),
                  flush=True)


if __name__ == "__main__":
    main()
