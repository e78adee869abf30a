"""Time SLAC's updates alone at the paper's sizes, for each conv compute type and decoder upsampling.

    python experiments/bench_slac_update.py [--dtypes float32 bfloat16] [--upsamples transpose subpixel]
                                            [--updates update pretrain_update] [--steps 50] [--small]
                                            [--breakdown] [--agent.NAME VALUE ...]

For each update (full: model + actor-critic, `update`; model only, `pretrain_update`) and setting
(conv type x `agent.decoder_upsample`):
one jitted `lax.scan` of --steps updates on a fixed random batch (gpu preset: 256 sequences of
9 uint8 64x64x3 frames); one JSON line each with the compile time and ms per update (best of
--repeats runs, after one warm-up run), and `kernels`: the kernels one update launches in the
compiled scan (see `launches`). --small takes the cpu preset's shrunk model and 32x32 images, for
a quick check on a CPU. Each line also records the XLA_FLAGS it ran under. Extra --agent.NAME
VALUE options apply to every setting (e.g. --agent.cross_episodes true, whose filter also computes
the restart at every step).

--breakdown times, instead, the parts of the model update one by one, each a forward and backward
pass on the model batch (32 sequences) with a gradient for every model parameter: the encoder
(`encode`), the decoder on fixed latents (`decode`), the 8-step filter on fixed features
(`filter`), and Adam's step over the model's parameters (`adam`), next to the whole
`pretrain_update`. Each of the first three also takes a plain gradient step on every model
parameter, timed alone as `sgd`: subtract it to read the part by itself. A part's ms divided by
its kernels says whether it is bound by arithmetic or by the number of kernels it launches.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import jax
import jax.numpy as jnp
import numpy as np
import optax

from envs.core import EnvSpec
from jaxrl_stack import networks
from jaxrl_stack.agents import slac
from jaxrl_stack.config import parse_overrides, resolve

# Instructions that run no kernel of their own: views, tuples and control flow.
_FREE = {"parameter", "get-tuple-element", "tuple", "bitcast", "constant", "while", "conditional", "call",
         "after-all", "partition-id", "replica-id", "opt-barrier"}


def launches(compiled) -> int:
    """Kernels one iteration of a compiled `lax.scan` launches, read from its optimised HLO: each
    instruction of the loop body counts one (a fusion, a library call for a convolution or a
    matmul, a copy...), except those that run none (_FREE); calls (such as a GPU's command
    buffers) count what they call, a nested loop counts its body once, and a conditional's
    branches are not counted."""
    comps, name, entry = {}, None, None
    for line in compiled.as_text().split("\n"):
        head = re.match(r"(ENTRY )?%?([\w.\-]+) .*\{$", line)
        if head and not line.startswith(" "):
            name = head.group(2)
            comps[name] = []
            entry = name if head.group(1) else entry
        elif name and line.startswith("  "):
            comps[name].append(line)

    def count(comp, seen):
        total = 0
        for line in comps.get(comp, ()):
            op = re.match(r"\s+(?:ROOT )?%?\S+ = .*? ([a-z][\w\-]*)\(", line)
            if not op:
                continue
            called = re.findall(r"(?:body|to_apply|calls)=%?([\w.\-]+)", line)
            if op.group(1) in ("while", "call") and called and called[0] not in seen:
                total += count(called[0], seen | {called[0]})
            elif op.group(1) not in _FREE:
                total += 1
        return total

    # The scan's loop: the while of the entry computation that carries the most values.
    loops = [line for line in comps[entry] if re.search(r" while\(", line)]
    if not loops:
        raise ValueError("no while loop in the compiled program")
    outer = max(loops, key=lambda line: line.split(" while(")[0].count(","))
    body = re.search(r"body=%?([\w.\-]+)", outer).group(1)
    return count(body, {body})


def batch_for(cfg: slac.Config, size: int, action_size: int, rng):
    length, b = slac.sequence_length(cfg), cfg.batch_size
    return dict(obs=dict(pixels=jnp.asarray(rng.integers(0, 256, (length, b, size, size, 3), dtype=np.uint8))),
                action=jnp.asarray(rng.uniform(-1, 1, (length, b, action_size)), jnp.float32),
                reward=jnp.asarray(rng.uniform(0, 1, (length, b)), jnp.float32),
                terminal=jnp.zeros((length, b), jnp.float32), first=jnp.zeros((length, b), jnp.float32),
                mask=jnp.ones((length, b), jnp.float32))


def timed(fn, state, batch, key, steps, repeats):
    def run(state, key):
        def body(s, k):
            s, m = fn(s, batch, k)
            return s, m["model_loss"]
        return jax.lax.scan(body, state, jax.random.split(key, steps))

    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(state, key).compile()
    compile_s = time.perf_counter() - t0
    kernels = launches(compiled)
    best = float("inf")
    for _ in range(repeats + 1):  # the first run warms up
        t0 = time.perf_counter()
        out = compiled(state, key)
        float(out[1][-1])
        best = min(best, time.perf_counter() - t0)
    return compile_s, 1e3 * best / steps, float(out[1][-1]), kernels


def parts(state, batch, key):
    """name -> fn(state, batch, key) -> (state, {"model_loss": scalar}) for each part of the model update."""
    cfg = state.config
    model, _, _ = slac.build_networks(cfg, state.spec)
    sub = jax.tree.map(lambda x: x[:, :cfg.model_batch_size], batch)
    images = slac.model_images(sub["obs"]["pixels"], state.spec)
    features = model.apply(state.model, images, method=slac.LatentModel.encode)
    first = slac.filter_starts(cfg, sub["first"])
    z1, z2, _, _ = slac.posterior(model, state.model, features, sub["action"], key, first)
    z = jnp.concatenate([z1, z2], -1)
    tx = slac.optimizer(cfg, cfg.model_lr)

    def with_grad(loss):  # a gradient step on the model's parameters (plain SGD, so Adam stays out)
        def fn(state, batch, key):
            value, grads = jax.value_and_grad(loss)(state.model, key)
            model = jax.tree.map(lambda p, g: p - 1e-9 * g, state.model, grads)
            return state.replace(model=model), {"model_loss": value}
        return fn

    def adam(state, batch, key):
        scale = 1e-3 * jax.random.normal(key, ())
        grads = jax.tree.map(lambda p: jnp.full_like(p, scale), state.model)
        updates, opt = tx.update(grads, state.model_opt, state.model)
        return state.replace(model=optax.apply_updates(state.model, updates), model_opt=opt), \
            {"model_loss": jnp.zeros(())}

    def sgd(state, batch, key):
        step = 1e-9 * jax.random.normal(key, ())
        model = jax.tree.map(lambda p: p - step, state.model)
        return state.replace(model=model), {"model_loss": jnp.zeros(())}

    return {
        "sgd": sgd,
        "encode": with_grad(lambda p, k: jnp.mean(model.apply(p, images, method=slac.LatentModel.encode))),
        "decode": with_grad(lambda p, k: jnp.mean(model.apply(p, z, method=slac.LatentModel.decode))),
        "filter": with_grad(lambda p, k: sum(jnp.mean(x) for x in slac.posterior(model, p, features, sub["action"], k, first))),
        "adam": adam,
        "pretrain_update": slac.pretrain_update,
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--dtypes", nargs="+", default=list(slac.CONV_DTYPES), choices=list(slac.CONV_DTYPES))
    p.add_argument("--upsamples", nargs="+", default=list(networks.UPSAMPLES), choices=list(networks.UPSAMPLES),
                   help="the decoder's ways of computing its stride-2 layers (agent.decoder_upsample)")
    p.add_argument("--updates", nargs="+", default=["update", "pretrain_update"],
                   choices=["update", "pretrain_update"])
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--small", action="store_true", help="shrunk model and 32x32 images")
    p.add_argument("--breakdown", action="store_true", help="time the parts of the model update (see above)")
    args, rest = p.parse_known_args()
    extra = parse_overrides(rest)  # --agent.NAME VALUE, for every setting (e.g. --agent.cross_episodes true)
    size, action_size = (32, 6) if args.small else (64, 6)
    profile = "cpu" if args.small else "gpu"  # the presets' agent sizes: shrunk, or the paper's
    spec = EnvSpec(obs={"pixels": jax.ShapeDtypeStruct((size, size, 3), jnp.uint8)}, action_size=action_size,
                   episode_length=250, action_repeat=4)

    def setting(dtype, upsample):
        cfg = resolve("cheetah_run_pixels", "slac", overrides={**extra, "agent.conv_dtype": dtype,
                                                               "agent.decoder_upsample": upsample},
                      profile=profile).agent_config
        return slac.init(jax.random.PRNGKey(0), spec, cfg), batch_for(cfg, size, action_size, np.random.default_rng(0))

    def report(dtype, upsample, name, fn, state, batch):
        c, ms, loss, kernels = timed(fn, state, batch, jax.random.PRNGKey(1), args.steps, args.repeats)
        print(json.dumps(dict(device=jax.devices()[0].device_kind, conv_dtype=dtype, decoder_upsample=upsample,
                              **extra, update=name, image=size,
                              steps=args.steps, compile_s=round(c, 1), ms=round(ms, 3), kernels=kernels,
                              us_per_kernel=round(1e3 * ms / max(kernels, 1), 2), last_model_loss=loss,
                              xla_flags=os.environ.get("XLA_FLAGS", ""))),
              flush=True)

    settings = [(d, u) for d in args.dtypes for u in args.upsamples]
    if args.breakdown:
        for dtype, upsample in settings:
            state, batch = setting(dtype, upsample)
            for name, fn in parts(state, batch, jax.random.PRNGKey(2)).items():
                report(dtype, upsample, name, fn, state, batch)
        return
    for name in args.updates:  # each update in every setting before the next update
        for dtype, upsample in settings:
            state, batch = setting(dtype, upsample)
            report(dtype, upsample, name, getattr(slac, name), state, batch)


if __name__ == "__main__":
    main()
