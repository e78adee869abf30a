"""Scripted oracle for the stacking task, wrapped as an agent (`--agent oracle`).

It does not learn: `update` is a no-op. `act` reads the flat state observation
of the `stack` env (or the "state" entry of a pixel observation) and applies
`envs.stack.oracle.policy` to every env.

Documented exception to "an agent never imports an env": the oracle is by
definition specific to one env, so its maths lives with that env
(envs/stack/oracle.py, next to the observation layout it reads) and this
module only adapts it to the Agent contract.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from envs.stack import layout
from envs.stack.oracle import policy


@dataclasses.dataclass(frozen=True)
class Config:
    batch_size: int = 1
    """Replay sample size (the oracle does not learn; kept small)."""
    noise: float = 0.0
    """Std of Gaussian action noise added when exploring (0: the pure oracle)."""


@struct.dataclass
class AgentState:
    step: jax.Array
    config: Config = struct.field(pytree_node=False)
    spec: Any = struct.field(pytree_node=False)


def _state_obs(obs):
    return obs.get("state") if isinstance(obs, dict) else obs


def init(key, spec, config: Config) -> AgentState:
    obs = _state_obs(spec.obs)
    size = obs.shape[-1] if obs is not None else None
    if size != layout.OBS_SIZE or spec.action_size != 5:
        raise ValueError(
            f"agent oracle needs the stack env's state observation ({layout.OBS_SIZE} floats, 5 actions), "
            f"got obs size {size} and {spec.action_size} actions; valid env: stack")
    return AgentState(step=jnp.zeros((), jnp.int32), config=config, spec=spec)


def sequence_length(config: Config) -> int:
    return 1


def batch_size(config: Config) -> int:
    return config.batch_size


def init_carry(state, num_envs):
    return ()


def act(state, carry, obs, first, key, explore):
    action = jax.vmap(policy)(_state_obs(obs).astype(jnp.float32))  # [N, 5]
    if explore and state.config.noise > 0:
        action = action + state.config.noise * jax.random.normal(key, action.shape)
    return jnp.clip(action, -1.0, 1.0), carry


def update(state, batch, key):
    return state.replace(step=state.step + 1), {}
