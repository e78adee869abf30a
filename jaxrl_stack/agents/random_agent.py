"""Uniform random actions: the baseline for raw env speed and a sanity check of the loop."""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxrl_stack.agents import Agent


@dataclasses.dataclass(frozen=True)
class Config:
    batch_size: int = 1
    """Replay sample size (the agent does not learn; kept small)."""


@struct.dataclass
class AgentState:
    step: jax.Array
    config: Config = struct.field(pytree_node=False)
    spec: Any = struct.field(pytree_node=False)


def init(key, spec, config: Config) -> AgentState:
    return AgentState(step=jnp.zeros((), jnp.int32), config=config, spec=spec)


def sequence_length(config: Config) -> int:
    return 1


def batch_size(config: Config) -> int:
    return config.batch_size


def act(state, carry, obs, first, key, explore):
    n = first.shape[0]
    return jax.random.uniform(key, (n, state.spec.action_size), minval=-1.0, maxval=1.0), carry


def update(state, batch, key):
    return state.replace(step=state.step + 1), {}


AGENT = Agent(doc=__doc__, Config=Config, init=init, act=act, update=update, sequence_length=sequence_length,
              batch_size=batch_size)
