"""The benchmarks' one timing rule: a first call (compile and warm-up), then the best of `repeats` calls."""
from __future__ import annotations

import time

import jax


def best_of(fn, *args, repeats: int):
    """(best seconds of `repeats` calls of fn(*args), seconds of the first call), each to the result being ready."""
    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first_s = time.perf_counter() - start
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return best, first_s


def training_chunks(runner, repeats: int):
    """Times a Runner's training chunk: (carry, metrics of the last chunk, best seconds of `repeats`
    chunks, seconds of the first chunk). The first chunk compiles and runs the warm-up; a pre-training
    agent is marked pre-trained first, so that the chunks time training's updates."""
    import jax.numpy as jnp

    carry = runner.init()
    if runner.program.pretrain is not None:
        carry = carry.replace(pretrained=jnp.ones_like(carry.pretrained))  # one flag per seed of a sweep
    start = time.perf_counter()
    carry, metrics = runner.chunk(carry)
    jax.block_until_ready(carry)
    first_s = time.perf_counter() - start
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        carry, metrics = runner.chunk(carry)
        jax.block_until_ready(carry)
        best = min(best, time.perf_counter() - start)
    return carry, metrics, best, first_s
