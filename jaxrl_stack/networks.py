"""Flax modules shared by the agents."""
from __future__ import annotations

from typing import Callable, Sequence

import flax.linen as nn
import jax.numpy as jnp


def activation(name: str) -> Callable:
    choices = {"relu": nn.relu, "elu": nn.elu, "mish": lambda x: x * jnp.tanh(nn.softplus(x)), "tanh": jnp.tanh,
               "silu": nn.silu, "gelu": nn.gelu}
    if name not in choices:
        raise ValueError(f"unknown activation {name!r}; valid: {', '.join(sorted(choices))}")
    return choices[name]


class MLP(nn.Module):
    """Dense layers with an optional LayerNorm before each activation; a linear head of `out_dim`."""

    hidden: Sequence[int]
    out_dim: int
    act: str = "relu"
    layer_norm: bool = False
    out_init_scale: float = 1.0

    @nn.compact
    def __call__(self, x):
        f = activation(self.act)
        for width in self.hidden:
            x = nn.Dense(width)(x)
            if self.layer_norm:
                x = nn.LayerNorm()(x)
            x = f(x)
        init = nn.initializers.variance_scaling(self.out_init_scale, "fan_avg", "uniform")
        return nn.Dense(self.out_dim, kernel_init=init)(x)
