"""What a seed sweep costs a conv net: SLAC's encoder for S seeds, vmapped, against S runs in a row.

    python experiments/bench_seed_convs.py [--seeds 2] [--batch 288] [--image 64] [--repeats 5]

A sweep (`jaxrl-stack sweep --seeds S`) vmaps the whole training program over seeds, so every conv
gets a batch of S kernels as well as S batches of images. JAX computes that as one grouped
convolution (feature_group_count = S), which a backend may run slower than S plain convolutions.
This times `ConvEncoder` (the gpu preset's sizes by default: 32 sequences x 9 frames of 64x64x3) on a
forward pass and on a forward and backward pass (gradient for the parameters and the images), for:

- `single`: one seed's parameters and images;
- `vmap`: S seeds, `jax.vmap` over parameters and images (what a sweep does).

One JSON line per (pass, form), with ms per call (best of --repeats, after a warm-up call) and
`per_seed_vs_single`: ms / S / single's ms, so 1.0 means a seed in the sweep costs what it costs
alone, and above 1.0 that S separate runs would be faster.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import jax
import jax.numpy as jnp

from jaxrl_stack.networks import ConvEncoder
from timing import best_of


def forms(encoder):
    """{(pass, form): jitted function} for the encoder; the "vmap" forms take every seed's parameters and images."""
    def forward(params, images):
        return encoder.apply(params, images)

    def backward(params, images):  # gradient of a scalar of the features for the parameters and images
        return jax.grad(lambda p, x: jnp.sum(encoder.apply(p, x) ** 2), argnums=(0, 1))(params, images)

    out = {}
    for name, fn in (("forward", forward), ("forward_backward", backward)):
        out[(name, "single")] = jax.jit(fn)
        out[(name, "vmap")] = jax.jit(jax.vmap(fn))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--batch", type=int, default=288, help="images per seed (default: 32 sequences x 9 frames)")
    p.add_argument("--image", type=int, default=64)
    p.add_argument("--base-depth", type=int, default=32)
    p.add_argument("--features", type=int, default=256)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)
    if args.seeds < 1:
        p.error(f"--seeds must be at least 1, got {args.seeds}")

    encoder = ConvEncoder(args.base_depth, args.features)
    keys = jax.random.split(jax.random.PRNGKey(0), args.seeds)
    images = jax.random.uniform(jax.random.PRNGKey(1), (args.seeds, args.batch, args.image, args.image, 3))
    params = jax.vmap(lambda k: encoder.init(k, images[0, :1]))(keys)
    single = {}
    for (pass_name, form), fn in forms(encoder).items():
        seeds = args.seeds if form == "vmap" else 1
        call = (params, images) if form == "vmap" else jax.tree.map(lambda x: x[0], (params, images))
        ms = best_of(fn, *call, repeats=args.repeats)[0] * 1e3
        if form == "single":
            single[pass_name] = ms
        per_seed = ms / seeds / single[pass_name]
        print(json.dumps({"device": jax.devices()[0].device_kind, "pass": pass_name, "form": form,
                          "seeds": seeds, "batch": args.batch, "image": args.image,
                          "ms": round(ms, 3), "per_seed_vs_single": round(per_seed, 3)}), flush=True)


if __name__ == "__main__":
    main()
