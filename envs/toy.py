"""A point mass on a line: a tiny pure-JAX env for tests and for debugging agents.

State (position, velocity); action is a force in [-1, 1]; reward is
1 - |position| (clipped at 0), so the optimal policy drives the mass to 0.
It terminates when |position| > 2, which exercises the no-bootstrap path.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from envs import core
from envs.core import State


class PointMass:
    action_size = 1
    observation_size = 2
    dt = 0.1

    def reset(self, key):
        pos = jax.random.uniform(key, (), minval=-1.0, maxval=1.0)
        obs = jnp.stack([pos, jnp.zeros(())])
        zero = jnp.zeros(())
        return State(data=obs, obs=obs, reward=zero, done=zero, metrics={"position": pos}, info={})

    def step(self, state, action):
        pos, vel = state.data
        vel = vel + self.dt * jnp.clip(action[0], -1.0, 1.0)
        pos = pos + self.dt * vel
        data = jnp.stack([pos, vel])
        reward = jnp.maximum(1.0 - jnp.abs(pos), 0.0)
        done = (jnp.abs(pos) > 2.0).astype(jnp.float32)
        return state.replace(data=data, obs=data, reward=reward, done=done, metrics={"position": pos})


OPTION_DOCS = {
    "episode_length": "Agent steps per episode before truncation.",
    "action_repeat": "Physics steps per agent step, with the action held and the rewards summed.",
}


def make(episode_length: int = 50, action_repeat: int = 1):
    """A point mass on a line, driven to 0: a tiny pure-JAX env for tests and debugging agents."""
    if episode_length < 1:
        raise ValueError(f"episode_length={episode_length} must be >= 1")
    return core.wrap(PointMass(), episode_length=episode_length, action_repeat=action_repeat)
