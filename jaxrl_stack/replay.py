"""A device-resident ring buffer of time steps, sampled as sequences.

Layout: every field is `[capacity_per_env, num_envs, ...]`; one `add` writes one
time step for all envs. Row t of env b holds

    obs[t]       the observation at time t (uint8 pixels stay uint8, stored once)
    action[t]    the action taken at obs[t] (ignored by the env if obs[t] was last)
    reward[t]    the reward received on arriving at obs[t]
    terminal[t]  obs[t] is a true termination (no bootstrap from it)
    first[t]     obs[t] is the first observation of an episode

A sample is `[L, batch, ...]` with `mask[l, i] = 1` while the sequence is still
inside the episode it started in. Sampled sequences never run across the write
head (rows are taken only from the chronologically valid window), and the mask
cuts them at an episode start. Each slot draws a few candidate starts and keeps
the first whose whole sequence is in one episode, so masks are rarely partial.
With `cross_episodes=True` a sequence may instead run on into the next episode
(the sampler then only avoids sequences whose last row is an episode's first, so
that the last transition is always a real one); its mask is all ones, and the
`first` rows say where the episodes start.

Because the env shows its last observation before auto-resetting (see
envs.core), a truncated episode's final row holds the true last observation:
a transition (obs[t], action[t]) -> (reward[t+1], obs[t+1]) with
terminal[t+1] = 0 bootstraps from it, and one with terminal[t+1] = 1 does not.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

NUM_CANDIDATES = 4


@struct.dataclass
class ReplayState:
    data: dict  # field -> [capacity_per_env, num_envs, ...]
    insert: jax.Array  # int32 [] next row to write
    size: jax.Array  # int32 [] rows written so far, at most capacity_per_env


def init(example: dict, capacity_per_env: int, num_envs: int) -> ReplayState:
    """`example` is one time step for one env (arrays or ShapeDtypeStructs)."""
    if capacity_per_env < 1 or num_envs < 1:
        raise ValueError(f"replay needs capacity_per_env >= 1 and num_envs >= 1, got {capacity_per_env}, {num_envs}")
    data = jax.tree.map(lambda x: jnp.zeros((capacity_per_env, num_envs) + tuple(x.shape), x.dtype), example)
    return ReplayState(data=data, insert=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def capacity(state: ReplayState) -> int:
    return jax.tree.leaves(state.data)[0].shape[0]


def add(state: ReplayState, step: dict) -> ReplayState:
    """Writes one time step `step` (fields [num_envs, ...]) at the write head."""
    cap = capacity(state)
    data = jax.tree.map(lambda buf, x: jax.lax.dynamic_update_index_in_dim(buf, x.astype(buf.dtype), state.insert, 0),
                        state.data, step)
    return state.replace(data=data, insert=(state.insert + 1) % cap, size=jnp.minimum(state.size + 1, cap))


def sample(state: ReplayState, key: jax.Array, batch_size: int, length: int, cross_episodes: bool = False) -> dict:
    """Samples `batch_size` sequences of `length` steps: fields [length, batch, ...] plus `mask`."""
    cap = capacity(state)
    num_envs = jax.tree.leaves(state.data)[0].shape[1]
    k_env, k_start = jax.random.split(key)
    env = jax.random.randint(k_env, (NUM_CANDIDATES, batch_size), 0, num_envs)
    # Chronological window: oldest row is insert - size; a start s needs s + length <= size.
    span = jnp.maximum(state.size - length + 1, 1)
    offset = jax.random.randint(k_start, (NUM_CANDIDATES, batch_size), 0, span)
    oldest = (state.insert - state.size) % cap
    t = jnp.arange(length)
    rows = (oldest + offset[..., None] + t) % cap  # [C, B, L]
    first = state.data["first"][rows, env[..., None]]  # [C, B, L]
    # Valid while no episode starts after the first step, and the window holds the sequence.
    if cross_episodes:  # valid unless the last row starts an episode
        mask = jnp.broadcast_to((first[..., -1:] == 0) | (length == 1), first.shape)
    else:
        inside = jnp.cumsum(first[..., 1:] > 0, axis=-1) == 0
        mask = jnp.concatenate([jnp.ones(first.shape[:-1] + (1,), bool), inside], axis=-1)
    mask = mask & (state.size >= length)
    full = mask.all(-1)  # [C, B]
    pick = jnp.argmax(full, axis=0)  # first full candidate, else candidate 0
    rows = jnp.take_along_axis(rows, pick[None, :, None], 0)[0].T  # [L, B]
    env = jnp.take_along_axis(env, pick[None], 0)[0]  # [B]
    mask = jnp.take_along_axis(mask, pick[None, :, None], 0)[0].T  # [L, B]
    out = jax.tree.map(lambda buf: buf[rows, env[None, :]], state.data)
    out["mask"] = mask.astype(jnp.float32)
    return out


def nbytes(state: ReplayState) -> int:
    return sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(state.data))
