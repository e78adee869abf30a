"""Scripted oracle for the stacking task, wrapped as an agent (`--agent oracle`).

It does not learn: its state, `update` (a no-op) and replay sizes are the
random agent's. `act` reads the flat state observation of the `stack` env (or
the "state" entry of a pixel observation) and applies
`envs.stack.oracle.policy` to every env.

Documented exception to "an agent never imports an env": the oracle is by
definition specific to one env, so its maths lives with that env
(envs/stack/oracle.py, next to the observation layout it reads) and this
module only adapts it to the Agent contract.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from envs.stack import layout
from envs.stack.oracle import policy
from jaxrl_stack.agents import random_agent


@dataclasses.dataclass(frozen=True)
class Config:
    batch_size: int = 1
    """Replay sample size (the oracle does not learn; kept small)."""
    noise: float = 0.0
    """Std of Gaussian action noise added when exploring (0: the pure oracle)."""


def _state_obs(obs):
    return obs.get("state") if isinstance(obs, dict) else obs


def init(key, spec, config: Config) -> random_agent.AgentState:
    obs = _state_obs(spec.obs)
    size = obs.shape[-1] if obs is not None else None
    if size != layout.OBS_SIZE or spec.action_size != 5:
        raise ValueError(
            f"agent oracle needs the stack env's state observation ({layout.OBS_SIZE} floats, 5 actions), "
            f"got obs size {size} and {spec.action_size} actions; valid env: stack")
    return random_agent.AgentState(step=jnp.zeros((), jnp.int32), config=config, spec=spec)


def act(state, carry, obs, first, key, explore):
    action = jax.vmap(policy)(_state_obs(obs).astype(jnp.float32))  # [N, 5]
    if explore and state.config.noise > 0:
        action = action + state.config.noise * jax.random.normal(key, action.shape)
    return jnp.clip(action, -1.0, 1.0), carry


# Learning, state and replay sizes are the random agent's: neither learns.
AGENT = dataclasses.replace(random_agent.AGENT, doc=__doc__, Config=Config, init=init, act=act, needs_state=True)
