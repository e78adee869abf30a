"""Saving and restoring: the agent state with orbax, and the whole training state as state.npz.

The orbax checkpoint (`save` / `restore`) holds what `eval` needs: parameters, targets, optimiser
states, temperature. state.npz (`save_state` / `load_state`) holds the whole training carry
(agent, replay, envs, keys, counters), so that a resumed run writes the rows an unbroken run would.
It is a zip of one array per leaf, each with the CRC-32 that zip keeps and checks when the array is
read, plus the hash of the run's config.json and the carry's structure: a truncated or damaged
file, or one of another run, is refused with a one-line ConfigError instead of being loaded.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import zipfile
from pathlib import Path

import jax
import numpy as np
from flax import serialization

from jaxrl_stack.config import ConfigError

STATE_FILE = "state.npz"
STATE_FORMAT = "jaxrl_stack.state/2"


def save(path, agent_state) -> Path:
    import orbax.checkpoint as ocp

    path = Path(path).resolve()
    tree = serialization.to_state_dict(jax.device_get(agent_state))
    tree = jax.tree.map(np.asarray, tree)
    with ocp.StandardCheckpointer() as ckpt:
        ckpt.save(path, tree, force=True)
    return path


def restore(path, target_state):
    """Restores into the structure of `target_state`: an agent state built with the same config, or with
    the agent's training-only options at their defaults (`Agent.training_only`), whose state has no place
    for what only training reads, such as a DAgger teacher's parameters. Those saved entries are left
    out; every entry the target has must be saved with its shape and dtype."""
    import orbax.checkpoint as ocp

    path = Path(path).resolve()
    abstract = jax.tree.map(np.asarray, serialization.to_state_dict(jax.device_get(target_state)))
    with ocp.StandardCheckpointer() as ckpt:
        saved = ckpt.restore(path)  # as saved: the target's entries are picked from it below
    return serialization.from_state_dict(target_state, _select(abstract, saved))


def _select(target, saved, where: str = ""):
    """The entries of the saved state dict that the target state dict has, checked against its arrays."""
    if target is None:
        return None
    if isinstance(target, dict):
        missing = [k for k in target if not isinstance(saved, dict) or k not in saved]
        if missing:
            raise ValueError(f"the checkpoint has no {where}{missing[0]}")
        return {k: _select(v, saved[k], f"{where}{k}/") for k, v in target.items()}
    value = np.asarray(saved)
    if value.shape != target.shape or value.dtype != target.dtype:
        raise ValueError(f"the checkpoint's {where.rstrip('/')} is {value.dtype}{list(value.shape)}, "
                         f"not {target.dtype}{list(target.shape)}")
    return value


def config_hash(config: dict) -> str:
    """A short hash of a run's config.json contents, which a state file must carry to be loaded into it."""
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:16]


def _structure(tree) -> str:
    """The carry's tree structure, shapes and dtypes, hashed: two carries with the same hash load into each other."""
    leaves, treedef = jax.tree.flatten(tree)
    text = re.sub(r" at 0x[0-9a-f]+", "", str(treedef)) + "".join(f"|{tuple(x.shape)}{np.dtype(x.dtype).str}" for x in leaves)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def save_state(path, carry, env_steps: int, wall_time: float, config: str):
    """Writes the whole training carry to `path` (state.npz): to a temporary file, synced to disk, then
    renamed over the old one, so that a kill at any moment leaves either the old or the new file.
    `config` is the run's `config_hash`."""
    path = Path(path)
    host = jax.device_get(carry)
    leaves = [np.asarray(x) for x in jax.tree.leaves(host)]
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, format=STATE_FORMAT, config_hash=config, structure=_structure(host), env_steps=env_steps,
                 wall_time=wall_time, **{f"leaf_{i}": x for i, x in enumerate(leaves)})
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)


def _damaged(path, e) -> ConfigError:
    return ConfigError(f"{path} is damaged or truncated ({e}); it cannot be resumed from: start the run "
                       f"again with --overwrite, or restore the file")


def state_info(path, config: str) -> tuple[int, float]:
    """(env_steps, wall_time) of a state file, after checking that it is whole and belongs to the run
    whose `config_hash` is `config`; reads only the file's index and small entries."""
    path = Path(path)
    try:
        with np.load(path) as data:
            if "format" not in data.files:  # written before state files carried a hash
                return int(data["env_steps"]), float(data["wall_time"])
            fmt, saved = str(data["format"]), str(data["config_hash"])
            steps, wall = int(data["env_steps"]), float(data["wall_time"])
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as e:
        raise _damaged(path, e) from None
    if fmt != STATE_FORMAT:
        raise ConfigError(f"{path} is a state file of format {fmt!r}; this version reads {STATE_FORMAT!r}")
    if saved != config:
        raise ConfigError(f"{path} was written by another run (config hash {saved}; this folder's config.json "
                          f"hashes to {config}); resume only from the state file its own run wrote")
    return steps, wall


def load_state(path, template, config: str, warn=print):
    """Restores a carry saved by `save_state` into the structure of `template` (arrays or
    jax.ShapeDtypeStruct); returns (carry of numpy arrays, env_steps, wall_time), for `Runner.place` to put on
    the devices. Refuses, with a one-line ConfigError,
    a damaged or truncated file, one of another run (`config` is this run's `config_hash`), or one
    whose arrays do not fit the template."""
    path = Path(path)
    steps, wall = state_info(path, config)
    leaves, treedef = jax.tree.flatten(template)
    try:
        with np.load(path) as data:
            legacy = "format" not in data.files
            if not legacy and str(data["structure"]) != _structure(template):
                raise ConfigError(f"{path} holds a training state of another shape than this run's; "
                                  f"was it written by another version or configuration?")
            count = sum(k.startswith("leaf_") for k in data.files)
            if count != len(leaves):
                raise ConfigError(f"{path} holds {count} arrays but this run's state has {len(leaves)}; "
                                  f"was it written by a run with another configuration?")
            saved = [data[f"leaf_{i}"] for i in range(count)]  # reading each array checks its CRC-32
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as e:
        raise _damaged(path, e) from None
    if legacy:
        warn(f"warning: {path} carries no config hash (written by an older version); loading it by its shapes")
    restored = []
    for i, (x, ref) in enumerate(zip(saved, leaves)):
        if x.shape != ref.shape:
            raise ConfigError(f"{path}: array {i} has shape {x.shape}, this run's state needs {ref.shape}")
        if x.dtype != ref.dtype:
            x = x.view(ref.dtype)  # e.g. bfloat16, stored as raw 2-byte values
        restored.append(x)
    return jax.tree.unflatten(treedef, restored), steps, wall
