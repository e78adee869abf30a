"""Saving and restoring the agent state with orbax (params, targets, optimizer states, temperature)."""
from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
from flax import serialization


def save(path, agent_state) -> Path:
    import orbax.checkpoint as ocp

    path = Path(path).resolve()
    tree = serialization.to_state_dict(jax.device_get(agent_state))
    tree = jax.tree.map(np.asarray, tree)
    with ocp.StandardCheckpointer() as ckpt:
        ckpt.save(path, tree, force=True)
    return path


def restore(path, target_state):
    """Restores into the structure of `target_state` (an agent state built with the same config)."""
    import orbax.checkpoint as ocp

    path = Path(path).resolve()
    abstract = jax.tree.map(np.asarray, serialization.to_state_dict(jax.device_get(target_state)))
    with ocp.StandardCheckpointer() as ckpt:
        tree = ckpt.restore(path, abstract)
    return serialization.from_state_dict(target_state, tree)
