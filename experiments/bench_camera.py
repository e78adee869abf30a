"""Throughput of the stack_pixels observation against the physics step alone.

    python experiments/bench_camera.py --num-envs 16 64
    python experiments/bench_camera.py --num-envs 256 1024 4096   # GPU

Prints one JSON line per measurement, then one summary line per env count:
  render       the observation alone (two cameras, each 64x64, pooled to 64x64x3)
  render_half  the observation rendered directly at half width (pool=False)
  physics      batched `stack` env step (`envs.batch_step`) (5 MJX substeps per 0.05 s control step)
  pixels_env   batched `stack_pixels` env step: physics + the 64x64x3 observation
Rates are env-frames/s: envs x steps / wall time, each a `lax.scan` of
`--steps` steps compiled once and timed over `--repeats` calls (best call).
`render_over_physics` is the render's time per frame over the physics step's.
"""
from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp

import envs
from timing import best_of

PARTS = ("render", "render_half", "physics", "pixels_env")  # run in this order


def _step_scan(env, steps):
    def run(state, key):
        def body(s, k):
            action = jax.random.uniform(k, s.reward.shape + (env.action_size,), minval=-1.0, maxval=1.0)
            return envs.batch_step(env)(s, action), None
        return jax.lax.scan(body, state, jax.random.split(key, steps))[0]
    return jax.jit(run)


def _render_scan(pixels_env, steps):
    def run(data):
        def body(total, i):
            # Nudge bodies and geoms each iteration so the loop body cannot be hoisted, and
            # consume every pixel so no part of the image is dead code.
            nudge = 1e-6 * i.astype(jnp.float32)
            moved = data.replace(xpos=data.xpos + nudge, geom_xpos=data.geom_xpos + nudge)
            frames = jax.vmap(pixels_env.render)(moved)
            return total + jnp.sum(frames, axis=(1, 2, 3), dtype=jnp.int32), None
        return jax.lax.scan(body, jnp.zeros(data.qpos.shape[0], jnp.int32), jnp.arange(steps))[0]
    return jax.jit(run)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[16])
    parser.add_argument("--steps", type=int, default=20, help="steps per timed call (one lax.scan)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated subset of {','.join(PARTS)}")
    args = parser.parse_args(argv)
    parts = args.parts.split(",")
    for part in parts:
        if part not in PARTS:
            raise ValueError(f"unknown part {part!r}; valid parts: {', '.join(PARTS)}")

    device = jax.devices()[0]
    physics_env = envs.make("stack")
    pixels_env = envs.make("stack_pixels", size=args.size)
    half_env = envs.make("stack_pixels", size=args.size, pool=False)
    # The renders come first (the point of the benchmark, and quick to compile), so
    # a run cut short by a time limit has already printed them.
    fps = {n: {} for n in args.num_envs}
    for name in PARTS:
        if name not in parts:
            continue
        for num_envs in args.num_envs:
            keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
            if name in ("render", "render_half"):
                data = jax.jit(jax.vmap(physics_env.reset))(keys).data
                env = pixels_env if name == "render" else half_env
                seconds, compile_s = best_of(_render_scan(env, args.steps), data, repeats=args.repeats)
            else:
                env = physics_env if name == "physics" else pixels_env
                state = jax.jit(jax.vmap(env.reset))(keys)
                seconds, compile_s = best_of(_step_scan(env, args.steps), state, jax.random.PRNGKey(1),
                                             repeats=args.repeats)
            fps[num_envs][name] = num_envs * args.steps / seconds
            print(json.dumps({"bench": "camera", "what": name, "num_envs": num_envs, "steps": args.steps,
                              "env_frames_per_s": round(fps[num_envs][name], 1), "seconds": round(seconds, 4),
                              "compile_s": round(compile_s, 1), "device": device.device_kind}), flush=True)
    for num_envs, rates in fps.items():
        summary = {"bench": "camera_summary", "num_envs": num_envs, "device": device.device_kind}
        summary.update({f"{name}_fps": round(value, 1) for name, value in rates.items()})
        for name in ("render", "render_half", "pixels_env"):
            if name in rates and "physics" in rates:
                summary[f"{name}_over_physics"] = round(rates["physics"] / rates[name], 3)
        print(json.dumps(summary), flush=True)


if __name__ == "__main__":
    main()
