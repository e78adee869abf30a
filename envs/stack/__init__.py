"""Stacking task (placeholder docstring)."""
from __future__ import annotations

from envs import core


def make(triplet: int = 1, episode_steps: int = 400, sparse: bool = False):
    from envs.stack.task import StackEnv
    return core.wrap(StackEnv(triplet=triplet, sparse=sparse), episode_length=episode_steps, action_repeat=1)
