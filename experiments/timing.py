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
