"""Any registered env as a Gymnasium vector env: numpy in and out, for code written against Gymnasium's vector API.

    from envs.gym import make_vec
    vec = make_vec("stack", num_envs=256, triplet=2)        # env options as keywords
    obs, infos = vec.reset(seed=0)
    obs, rewards, terminated, truncated, infos = vec.step(vec.action_space.sample())

The batch of envs lives on the default JAX device and is stepped by one compiled
program (`envs.batch_step` of the wrapped env, jitted once; the reset is jitted
once too); only the actions go in and the observations, rewards, flags and
metrics come out, as numpy arrays with a leading env axis.

Gymnasium conventions, and how ours map onto them:
  * Spaces: actions `Box(-1, 1, (num_envs, action_size), float32)`; observations
    `Box(-inf, inf, ..., float32)` for state vectors, and for pixel envs a `Dict`
    with `pixels` as `Box(0, 255, (H, W, C), uint8)` (and `state`, with
    `include_state=True`), batched with `gymnasium.vector.utils.batch_space`.
  * Auto-reset: `AutoresetMode.NEXT_STEP` (Gymnasium's default, declared in
    `metadata["autoreset_mode"]`). It is our envs' own convention (`envs.core`):
    the step that ends an episode returns its last observation; the next step of
    that env ignores its action and returns a fresh random start, with reward 0
    and both flags false.
  * `terminated` is `done` without `info["truncation"]` (a true end: no
    bootstrap); `truncated` is `info["truncation"]` (the time limit).
  * `infos` is a dict of arrays with a leading env axis: the env's metrics
    (for stack its stage, grasp and success; for some locomotion tasks
    Playground's reward terms, for others none).
  * Seeding: `reset(seed=s)` restarts the key chain at `jax.random.PRNGKey(s)`;
    every reset then draws `key, sub = split(key)` and starts env i from
    `jax.vmap(env.reset)(split(sub, num_envs))[i]`, so a JAX user reproduces a
    Gymnasium rollout. `reset()` without a seed continues the chain
    (and a first unseeded reset draws its seed from `np_random`).
  * `render()` (with `render_mode="rgb_array"`) returns a tuple of uint8
    `[height, width * cameras, 3]` frames, one per env, of the current states,
    drawn by the same ray-cast camera as the pixel observations
    (`envs/camera.py`); cameras default to a pixel env's own, else camera 0.

Gymnasium is an optional extra (`pip install -e '.[gym]'`); nothing else in
`envs` imports this module.
"""
from __future__ import annotations

try:
    from gymnasium import spaces
    from gymnasium.vector import AutoresetMode, VectorEnv
    from gymnasium.vector.utils import batch_space
except ImportError:
    raise ImportError("envs.gym needs gymnasium, an optional extra: pip install -e '.[gym]'") from None

import jax
import jax.numpy as jnp
import numpy as np

import envs

RENDER_MODES = ("rgb_array",)


def make_vec(name: str, num_envs: int = 1, *, render_mode: str | None = None,
             render_size: tuple[int, int] = (240, 320), render_cameras=None, **options) -> "JaxVectorEnv":
    """`num_envs` copies of the registered env `name` as a `gymnasium.vector.VectorEnv`.

    `options` are the env's factory options (`jaxrl-stack list --env NAME`).
    `render_size` is (height, width) of each camera's image in `render()`;
    `render_cameras` names or numbers the MJCF cameras drawn side by side.
    Bad arguments raise a one-line ValueError before anything is compiled.
    """
    if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
        raise ValueError(f"num_envs={num_envs!r} must be an integer >= 1")
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode={render_mode!r} is not valid; valid: None, {', '.join(map(repr, RENDER_MODES))}")
    env = envs.make(name, **options)  # validates the name and the option names
    return JaxVectorEnv(env, num_envs, name=name, render_mode=render_mode, render_size=render_size,
                        render_cameras=render_cameras)


def _space(obs, batch_shape=()):
    """The Gymnasium space of one observation pytree of ShapeDtypeStructs."""
    if isinstance(obs, dict):
        return spaces.Dict({key: _space(value) for key, value in obs.items()})
    if obs.dtype == jnp.uint8:
        return spaces.Box(0, 255, tuple(obs.shape), np.uint8)
    return spaces.Box(-np.inf, np.inf, tuple(obs.shape), np.dtype(obs.dtype))


def _numpy(tree):
    """Host numpy arrays the caller owns (writable, sharing no buffer with the device or each other)."""
    return jax.tree.map(lambda x: x if x.flags.writeable else x.copy(), jax.device_get(tree))


def _outputs(state):
    """What a Gymnasium step returns, computed on the device: (obs, reward, terminated, truncated, infos)."""
    done = state.done > 0
    truncated = state.info["truncation"] > 0
    return state.obs, state.reward, done & ~truncated, truncated, dict(state.metrics)


class JaxVectorEnv(VectorEnv):
    """A batch of one JAX env behind Gymnasium's vector API (see the module docstring)."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": list(RENDER_MODES)}

    def __init__(self, env, num_envs: int, name: str = "", render_mode: str | None = None,
                 render_size: tuple[int, int] = (240, 320), render_cameras=None):
        self.jax_env = env
        self.name = name
        self.num_envs = num_envs
        self.render_mode = render_mode
        spec = envs.spec(env)
        self.single_observation_space = _space(spec.obs)
        self.single_action_space = spaces.Box(-1.0, 1.0, (spec.action_size,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        can_render = getattr(env.unwrapped, "mj_model", None) is not None
        self.metadata = dict(self.metadata, render_modes=list(RENDER_MODES) if can_render else [],
                             render_fps=_fps(env))
        self._render = _renderer(env, name, render_size, render_cameras) if render_mode else None

        def reset(key):
            key, sub = jax.random.split(key)
            state = jax.vmap(env.reset)(jax.random.split(sub, num_envs))
            return key, state, _outputs(state)

        step_batch = envs.batch_step(env)

        def step(state, actions):
            state = step_batch(state, actions)
            return state, _outputs(state)

        self._reset_fn = jax.jit(reset)
        self._step_fn = jax.jit(step, donate_argnums=0)
        self._key = None
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Starts every env afresh: (observations, infos)."""
        if seed is not None and (not isinstance(seed, (int, np.integer)) or isinstance(seed, bool)
                                 or not 0 <= seed < 2**63):
            raise ValueError(f"seed={seed!r} must be an integer in [0, 2**63)")
        if options:
            raise ValueError(f"reset options {sorted(options)} are not supported; valid options: (none) "
                             f"(every env auto-resets on the step after its episode ends)")
        seed = None if seed is None else int(seed)
        super().reset(seed=seed)  # seeds np_random, as Gymnasium expects
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        elif self._key is None:
            self._key = jax.random.PRNGKey(int(self.np_random.integers(2**63)))
        self._key, self._state, out = self._reset_fn(self._key)
        obs, _, _, _, infos = _numpy(out)
        return obs, infos

    def step(self, actions):
        """One step of every env: (observations, rewards, terminated, truncated, infos)."""
        if self._state is None:
            raise RuntimeError("call reset() before step()" if not self.closed else "the env is closed")
        actions = np.asarray(actions, np.float32)
        if actions.shape != self.action_space.shape:
            raise ValueError(f"actions of shape {actions.shape} do not fit the action space; "
                             f"valid shape: {self.action_space.shape} (num_envs, action_size)")
        self._state, out = self._step_fn(self._state, actions)
        return _numpy(out)

    def render(self):
        """A tuple of uint8 [H, W, 3] frames, one per env, of the current states."""
        if self._render is None:
            raise ValueError(f"render() needs render_mode='rgb_array' (this env has render_mode={self.render_mode!r})")
        if self._state is None:
            raise RuntimeError("call reset() before render()")
        return tuple(np.array(self._render(self._state.data)))

    def close_extras(self, **kwargs):
        self._state = None

    def __repr__(self):
        return f"JaxVectorEnv({self.name or type(self.jax_env.unwrapped).__name__}, num_envs={self.num_envs})"


def _fps(env) -> float:
    from envs.video import episode_fps

    return episode_fps(env)


def _renderer(env, name: str, render_size, render_cameras):
    """A jitted function of batched mjx.Data -> uint8 [N, H, W * cameras, 3], or a one-line error."""
    base = env.unwrapped
    if getattr(base, "mj_model", None) is None:
        raise ValueError(f"env {name!r} has no MuJoCo model to render; valid render_mode for it: None")
    if (not isinstance(render_size, (tuple, list)) or len(render_size) != 2
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 1 for s in render_size)):
        raise ValueError(f"render_size={render_size!r} must be (height, width), two integers >= 1")
    from mujoco import mjx

    from envs.camera import Renderer

    renderer = getattr(env, "renderer", None) or Renderer(base.mj_model)
    cameras = render_cameras if render_cameras is not None else getattr(env, "cameras", (0,))
    cameras = (cameras,) if isinstance(cameras, (str, int)) else tuple(cameras)
    cameras = tuple(renderer.camera_id(c) for c in cameras)
    if not cameras:
        raise ValueError("render_cameras=() names no camera; give at least one camera name or number")
    height, width = render_size
    mjx_model = getattr(base, "mjx_model", None)

    def one(data):
        if mjx_model is not None:  # a reset may leave the camera poses uncomputed
            data = mjx.camlight(mjx_model, data)
        return jnp.concatenate([renderer.render(data, c, height, width).rgb for c in cameras], axis=1)

    return jax.jit(jax.vmap(one))


__all__ = ["JaxVectorEnv", "make_vec"]
