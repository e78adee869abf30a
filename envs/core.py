"""The Env contract, the State pytree and the wrappers every registered env gets.

An env is written for a single instance; batching is `jax.vmap`. The contract
mirrors MuJoCo Playground's `MjxEnv` (reset/step/observation_size/action_size)
so its tasks plug in with a thin adapter.

Episode conventions (shared with the replay buffer):
  * `info["first"]`      this observation is the first of an episode.
  * `done`               this observation is the last of an episode, for any reason.
  * `info["truncation"]` the episode ended because of the time limit
                         (so `done & ~truncation` is a true termination: no bootstrap).
  * `tasks`              optional attribute (key, ids) of an env whose episodes each
                         draw one of several tasks: `info[key]` holds the episode's
                         id, one of `ids`; evaluation then also reports success,
                         return and the number of episodes per task (the stack env
                         under `triplet=0`: ("triplet", (1, ..., 5))).
After a `done` state, the next `step` ignores its action and returns a fresh
random reset (`first=True`, reward 0). The terminal observation is therefore
seen by the agent and stored in the replay, which is what lets a truncated
transition bootstrap from the true last observation.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Protocol

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class State:
    data: Any  # mjx.Data (or any pytree the env needs)
    obs: Any  # float32 [obs_dim] or {"pixels": uint8 [H, W, C], "state": float32 [D]}
    reward: jax.Array  # float32 []
    done: jax.Array  # float32 [] (1.0 on the last observation of an episode)
    metrics: dict  # float32 scalars, same keys after reset and step
    info: dict  # anything else; wrappers add "first", "truncation", "steps", "reset_key"


class Env(Protocol):
    def reset(self, key: jax.Array) -> State: ...

    def step(self, state: State, action: jax.Array) -> State: ...

    @property
    def observation_size(self) -> Any: ...

    @property
    def action_size(self) -> int: ...


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """What an agent may know about an env: shapes and dtypes, nothing else."""

    obs: Any  # pytree of jax.ShapeDtypeStruct for one observation
    action_size: int
    episode_length: int  # agent steps per episode (after action repeat)
    action_repeat: int

    @property
    def has_pixels(self) -> bool:
        return isinstance(self.obs, dict) and "pixels" in self.obs


def spec(env: "Wrapper") -> EnvSpec:
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    obs = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), state.obs)
    return EnvSpec(
        obs=obs,
        action_size=int(env.action_size),
        episode_length=int(getattr(env, "episode_length", 0)),
        action_repeat=int(getattr(env, "action_repeat", 1)),
    )


class Wrapper:
    """Forwards everything to the wrapped env; subclasses override reset/step."""

    def __init__(self, env):
        self.env = env

    def reset(self, key):
        return self.env.reset(key)

    def step(self, state, action):
        return self.env.step(state, action)

    def step_batch(self, states, actions):
        """`step` over a leading env axis. Wrappers that can do better than `jax.vmap`
        (auto-reset: compute resets only when some env needs one) override it."""
        return jax.vmap(self.step)(states, actions)

    def __getattr__(self, name):
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    @property
    def unwrapped(self):
        return getattr(self.env, "unwrapped", self.env)


def _canonical(x):
    x = jnp.asarray(x)
    if jnp.issubdtype(x.dtype, jnp.floating):
        return jax.lax.convert_element_type(x, jnp.float32)
    if x.dtype == jnp.int64:
        return jax.lax.convert_element_type(x, jnp.int32)
    return jax.lax.convert_element_type(x, x.dtype)  # drops weak_type


class Canonicalize(Wrapper):
    """Fixes dtypes and drops weak types so reset and step return identical pytrees.

    Playground states change weak_type between reset and step (e.g. `data.time`),
    which recompiles a jitted step and is an invalid `lax.scan` carry.
    """

    def reset(self, key):
        return jax.tree.map(_canonical, self.env.reset(key))

    def step(self, state, action):
        return jax.tree.map(_canonical, self.env.step(state, action))

    def step_batch(self, states, actions):
        return jax.tree.map(_canonical, self.env.step_batch(states, actions))


class ActionRepeat(Wrapper):
    """Repeats each action `action_repeat` times, summing rewards, stopping at done."""

    def __init__(self, env, action_repeat: int):
        super().__init__(env)
        if action_repeat < 1:
            raise ValueError(f"action_repeat={action_repeat} must be >= 1")
        self.action_repeat = action_repeat

    def step(self, state, action):
        if self.action_repeat == 1:
            return self.env.step(state, action)

        def body(carry, _):
            s, total = carry
            nxt = self.env.step(s, action)
            # Once the inner env is done, freeze it (keep its terminal state).
            nxt = jax.tree.map(lambda a, b: jnp.where(s.done > 0, a, b), s, nxt)
            total = total + jnp.where(s.done > 0, 0.0, nxt.reward)
            return (nxt, total), None

        start = state.replace(done=jnp.zeros_like(state.done))
        (out, total), _ = jax.lax.scan(body, (start, jnp.zeros_like(state.reward)), None, self.action_repeat)
        return out.replace(reward=total)


class EpisodeLimit(Wrapper):
    """Ends an episode after `episode_length` agent steps, flagging it as truncation."""

    def __init__(self, env, episode_length: int):
        super().__init__(env)
        if episode_length < 1:
            raise ValueError(f"episode_length={episode_length} must be >= 1")
        self.episode_length = episode_length

    def reset(self, key):
        state = self.env.reset(key)
        info = dict(state.info, steps=jnp.zeros((), jnp.int32), truncation=jnp.zeros((), jnp.float32))
        return state.replace(done=jnp.zeros((), jnp.float32), info=info)

    def step(self, state, action):
        nxt = self.env.step(state, action)
        steps = state.info["steps"] + 1
        terminated = nxt.done > 0
        timeout = steps >= self.episode_length
        truncation = jnp.where(timeout & ~terminated, 1.0, 0.0).astype(jnp.float32)
        done = jnp.where(terminated | timeout, 1.0, 0.0).astype(jnp.float32)
        info = dict(nxt.info, steps=steps, truncation=truncation)
        return nxt.replace(done=done, info=info)


class AutoReset(Wrapper):
    """After a done state, the next step draws a fresh random initial state.

    The reset key is carried in `info["reset_key"]` and split on every reset, so
    every episode starts from a new random state (not a cached one).

    Under `jax.vmap`, `step` computes both the step and the reset for every env
    and selects; some resets are far dearer than a step (DM-Control's cheetah
    settles for hundreds of physics steps), so `step_batch` computes the resets
    only on the steps where some env needs one (a `lax.cond` on the whole batch).
    """

    def reset(self, key):
        key, reset_key = jax.random.split(key)
        state = self.env.reset(key)
        info = dict(state.info, first=jnp.ones((), jnp.float32), reset_key=reset_key)
        return state.replace(info=info)

    def _fresh(self, state):
        _, key = jax.random.split(state.info["reset_key"])
        fresh = self.env.reset(key)
        return fresh.replace(reward=jnp.zeros_like(state.reward))

    def _advance(self, state, action):
        inner = state.replace(info={k: v for k, v in state.info.items() if k not in ("first", "reset_key")})
        return self.env.step(inner, action)

    @staticmethod
    def _mark(nxt, state, was_done):
        reset_key, _ = jax.random.split(state.info["reset_key"])
        info = dict(nxt.info, first=jnp.where(was_done, 1.0, 0.0).astype(jnp.float32), reset_key=reset_key)
        return nxt.replace(info=info)

    def step(self, state, action):
        was_done = state.done > 0
        nxt = jax.lax.cond(was_done, lambda _: self._fresh(state), lambda _: self._advance(state, action), None)
        return self._mark(nxt, state, was_done)

    def step_batch(self, states, actions):
        was_done = states.done > 0  # [N]
        stepped = jax.vmap(self._advance)(states, actions)

        def with_resets(_):
            fresh = jax.vmap(self._fresh)(states)
            pick = lambda a, b: jnp.where(was_done.reshape(was_done.shape + (1,) * (a.ndim - 1)), a, b)  # noqa: E731
            return jax.tree.map(pick, fresh, stepped)

        nxt = jax.lax.cond(jnp.any(was_done), with_resets, lambda _: stepped, None)
        return jax.vmap(self._mark)(nxt, states, was_done)


class ImageObs(Wrapper):
    """Replaces the observation with `render(state.data)` (and optionally the state vector beside it).

    The base of the pixel wrappers: a subclass gives `render` (un-batched data -> uint8 [H, W, C]) and
    `pixels_shape`. The inner env's own observation is kept in info["state_obs"] and restored before
    each inner step.
    """

    def __init__(self, env, include_state: bool = False):
        super().__init__(env)
        self.include_state = include_state

    def render(self, data):
        raise NotImplementedError

    @property
    def pixels_shape(self) -> tuple:
        raise NotImplementedError

    def _observe(self, state):
        obs = {"pixels": self.render(state.data)}
        if self.include_state:
            obs["state"] = _flat(state.obs)
        return state.replace(obs=obs, info=dict(state.info, state_obs=state.obs))

    def reset(self, key):
        return self._observe(self.env.reset(key))

    @staticmethod
    def _inner(state):
        """The inner env's own state: its observation back in place (batched or not)."""
        info = dict(state.info)
        return state.replace(obs=info.pop("state_obs"), info=info)

    def step(self, state, action):
        return self._observe(self.env.step(self._inner(state), action))

    def step_batch(self, states, actions):
        return jax.vmap(self._observe)(self.env.step_batch(self._inner(states), actions))

    @property
    def observation_size(self):
        size = {"pixels": self.pixels_shape}
        if self.include_state:
            inner = jax.eval_shape(self.env.reset, jax.random.PRNGKey(0)).obs
            size["state"] = (sum(int(x.size) for x in jax.tree.leaves(inner)),)
        return size


def _flat(obs):
    return jnp.concatenate([jnp.ravel(x).astype(jnp.float32) for x in jax.tree.leaves(obs)])


def batch_step(env):
    """`step` over a leading env axis: the env's own `step_batch` where it has one, else `jax.vmap`.

    Envs are independent, so under a further `jax.vmap` (a seed sweep: [seeds, envs, ...])
    the returned function merges the two axes into one env axis and steps that. This keeps the
    auto-reset's batch-level `lax.cond` a real branch; a plain vmap would turn it into a
    select that runs the reset on every step.
    """
    inner = getattr(env, "step_batch", None) or jax.vmap(env.step)

    @jax.custom_batching.custom_vmap
    def step(states, actions):
        return inner(states, actions)

    @step.def_vmap
    def _merged(axis_size, in_batched, states, actions):
        def merge(x, batched):
            x = x if batched else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x))
            return x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:])

        flat = [jax.tree.map(merge, arg, batched) for arg, batched in zip((states, actions), in_batched)]
        out = step(*flat)  # recursive: an outer vmap merges its axis too
        out = jax.tree.map(lambda x: x.reshape((axis_size, x.shape[0] // axis_size) + x.shape[1:]), out)
        return out, jax.tree.map(lambda _: True, out)

    return step


def wrap(env, episode_length: int, action_repeat: int = 1):
    """The standard stack: canonical dtypes, action repeat, time limit, auto-reset."""
    env = Canonicalize(env)
    env = ActionRepeat(env, action_repeat)
    env = EpisodeLimit(env, episode_length)
    env = AutoReset(env)
    return Canonicalize(env)
