"""A point mass on a line: a tiny pure-JAX env for tests and for debugging agents.

`toy_point_pixels` is the same task seen as an image (`draw_point`), optionally with the state
beside it: the cheap pixel env of tests.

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
    "size": "toy_point_pixels: image height and width in pixels (at least 8).",
    "include_state": "toy_point_pixels: also observe (position, velocity), as obs['state'] beside obs['pixels'].",
}


def make(episode_length: int = 50, action_repeat: int = 1):
    """A point mass on a line, driven to 0: a tiny pure-JAX env for tests and debugging agents."""
    if episode_length < 1:
        raise ValueError(f"episode_length={episode_length} must be >= 1")
    return core.wrap(PointMass(), episode_length=episode_length, action_repeat=action_repeat)


def draw_point(data, size: int):
    """uint8 [size, size, 3] of the point mass's data (position, velocity): a red column at the position
    and a green one at the velocity, each of [-2, 2] spread across the width, so one frame shows the state."""
    columns = jnp.arange(size)

    def line(x):
        at = jnp.clip(jnp.round((x + 2.0) / 4.0 * (size - 1)), 0, size - 1)
        return jnp.where(columns == at, 255, 0).astype(jnp.uint8)

    row = jnp.stack([line(data[0]), line(data[1]), jnp.zeros(size, jnp.uint8)], -1)  # [size, 3]
    return jnp.broadcast_to(row, (size, size, 3))


class PointPixels(core.ImageObs):
    """The point mass seen as an image (`draw_point`), with its (position, velocity) as obs["state"]
    when include_state."""

    def __init__(self, env, size: int, include_state: bool = False):
        super().__init__(env, include_state)
        self.size = size

    def render(self, data):
        return draw_point(data, self.size)

    @property
    def pixels_shape(self) -> tuple:
        return (self.size, self.size, 3)


def make_pixels(episode_length: int = 50, action_repeat: int = 1, size: int = 16, include_state: bool = False):
    """The point mass seen as an image (`draw_point`): the cheap pixel env of tests and debugging."""
    if not isinstance(size, int) or isinstance(size, bool) or size < 8:
        raise ValueError(f"size={size!r} must be an integer >= 8")
    return PointPixels(make(episode_length, action_repeat), size, include_state)
