"""Pixel observations: `obs = {"pixels": uint8 [H, W, C], "state": float32 [D] (optional)}`.

`Pixels` is the outermost wrapper, around the standard stack of
`envs.core.wrap`, so it renders once per agent step (not per physics sub-step
of the action repeat) from `state.data` after every reset, step and auto-reset.
The inner env's own observation is kept in `info["state_obs"]` and restored
before each inner step, so the inner wrappers see exactly what they produced.

Views:
  * stack_pixels, view="side_by_side" (default, the SLAC-on-stacking view): the
    `front_left` and `front_right` cameras, each rendered square at size x size,
    side by side (size x 2 size) and reduced to size x size by averaging pairs
    of columns. Rendering each camera directly at half width (one ray per
    output pixel, same field of view) is *not* the same image: on stack
    states 4% of pixels differ by more than 8/255 (object edges and the table
    texture; mean difference 1.1/255), so the default renders full width and
    pools; `pool=False` renders at half width instead (half the rays).
  * stack_pixels, view="channels": both cameras at size x size, stacked on
    the channel axis (size x size x 6).
  * locomotion: one camera at size x size, camera 0 of the task's XML as in the
    DM-Control-from-pixels benchmarks (cartpole: the fixed front camera;
    cheetah, walker: the "side" camera that tracks the torso's centre of mass).

`frames=k` (every view) observes the last k images on the channel axis, oldest first, so a policy
that reads one observation sees motion (DrQ and the DM-Control-from-pixels agents stack 3). The
first observation of an episode repeats its image k times. The replay then holds k images per step.

`supersample=k` (every view) casts k x k rays per output pixel and averages them:
anti-aliasing, at k^2 times the rays. MuJoCo's own offscreen renderer, which
dm_control's pixel benchmarks use, multisamples 4 times per pixel by default
(`visual/quality offsamples = 4`); the default here, k = 1, casts one ray per pixel.
"""
from __future__ import annotations

import inspect

import jax
import jax.numpy as jnp
from mujoco import mjx

from envs import core
from envs.camera import Renderer

STACK_CAMERAS = ("front_left", "front_right")
STACK_VIEWS = ("side_by_side", "channels")

OPTION_DOCS = {
    "size": "Image height and width in pixels (at least 8; even for the side_by_side view).",
    "view": "How the stack's two front cameras form one image: side_by_side (pooled to size x size) or "
            "channels (size x size x 6).",
    "camera": "Camera index in the task's XML; 0 is the DM-Control pixel benchmarks' camera.",
    "include_state": "Also observe the env's state vector, as obs['state'] beside obs['pixels'].",
    "pool": "side_by_side: render each camera at full width and average column pairs (False: half width, "
            "half the rays).",
    "supersample": "Rays per pixel side (1-4), averaged: anti-aliasing at supersample^2 times the rays.",
    "frames": "Images per observation (1-8): the last ones on the channel axis, oldest first; an episode's "
              "first observation repeats its image.",
    "action_repeat": "Control steps per agent step, with the action held; 0 takes the task's usual repeat.",
    "episode_steps": "Control steps per episode before action repeat (DM-Control: 1000).",
}


class Pixels(core.ImageObs):
    """Replaces the observation with rendered pixels (and optionally the state vector).

    `cameras`: camera names or ids; `layout`: "single", "side_by_side" or
    "channels"; `pool`: for side_by_side, render each camera square and average
    column pairs (True) or render each at half width directly (False); `frames`: images per
    observation, the last ones on the channel axis.
    """

    def __init__(self, env, cameras, size: int, layout: str = "single", include_state: bool = False,
                 pool: bool = True, renderer: Renderer | None = None, supersample: int = 1, frames: int = 1):
        super().__init__(env, include_state)
        self.renderer = renderer or Renderer(env.unwrapped.mj_model)
        # Camera poses are recomputed before rendering: an env's reset may run only
        # mjx.kinematics, which leaves data.cam_xpos / cam_xmat at zero.
        self._mjx_model = getattr(env.unwrapped, "mjx_model", None)
        self.cameras = tuple(self.renderer.camera_id(c) for c in cameras)
        self.size = size
        self.layout = layout
        self.pool = pool
        self.supersample = supersample
        self.frames = frames

    def reset(self, key):
        return self._stacked(super().reset(key), None)

    def step(self, state, action):
        return self._stacked(super().step(state, action), state.obs["pixels"])

    def step_batch(self, states, actions):
        return jax.vmap(self._stacked)(super().step_batch(states, actions), states.obs["pixels"])

    def _stacked(self, state, previous):
        """The new image after the previous observation's last frames - 1, or repeated on an episode's
        first observation (one un-batched state)."""
        if self.frames == 1:
            return state
        image = state.obs["pixels"]
        repeated = jnp.concatenate([image] * self.frames, axis=-1)
        if previous is not None:
            shifted = jnp.concatenate([previous[..., image.shape[-1]:], image], axis=-1)
            repeated = jnp.where(state.info["first"] > 0, repeated, shifted)
        return state.replace(obs=dict(state.obs, pixels=repeated))

    def render(self, data):
        """uint8 [size, size, C] from one un-batched mjx.Data."""
        if self._mjx_model is not None:
            data = mjx.camlight(self._mjx_model, data)
        n, k, size = len(self.cameras), self.supersample, self.size
        if self.layout == "side_by_side" and not self.pool:
            width = size // n
            frames = [self.renderer.render(data, c, size * k, width * k, aspect=1.0).rgb for c in self.cameras]
            return _mean_pool(jnp.concatenate(frames, axis=1), k, k)
        frames = [self.renderer.render(data, c, size * k, size * k).rgb for c in self.cameras]
        if self.layout == "channels":
            return jnp.concatenate([_mean_pool(f, k, k) for f in frames], axis=-1)
        if self.layout == "side_by_side":  # [size k, n size k, 3] -> [size, size, 3]
            return _mean_pool(jnp.concatenate(frames, axis=1), k, n * k)
        return _mean_pool(frames[0], k, k)

    @property
    def pixels_shape(self) -> tuple:
        channels = 3 * len(self.cameras) if self.layout == "channels" else 3
        return (self.size, self.size, channels * self.frames)


def _mean_pool(image, rows: int, cols: int):
    """uint8 [H, W, C] -> the mean of each rows x cols block, rounded: [H / rows, W / cols, C]."""
    if rows == cols == 1:
        return image
    h, w, c = image.shape
    blocks = image.astype(jnp.float32).reshape(h // rows, rows, w // cols, cols, c)
    return jnp.round(blocks.mean(axis=(1, 3))).astype(jnp.uint8)


def _check(size: int, view: str | None = None, views=STACK_VIEWS, supersample: int = 1, frames: int = 1):
    if not isinstance(frames, int) or isinstance(frames, bool) or not 1 <= frames <= 8:
        raise ValueError(f"frames={frames!r} is not valid; valid: 1 to 8 (images per observation)")
    if not isinstance(supersample, int) or isinstance(supersample, bool) or not 1 <= supersample <= 4:
        raise ValueError(f"supersample={supersample!r} is not valid; valid: 1, 2, 3, 4 (rays per pixel side)")
    if view is not None and view not in views:
        raise ValueError(f"view={view!r} is not valid; valid views: {', '.join(views)}")
    if not isinstance(size, int) or size < 8:
        raise ValueError(f"size={size!r} must be an integer >= 8")
    if view == "side_by_side" and size % 2:
        raise ValueError(f"size={size} must be even for view='side_by_side' (each camera fills half the width)")


def make_stack_pixels(size: int = 64, view: str = "side_by_side", include_state: bool = False, pool: bool = True,
                      supersample: int = 1, frames: int = 1, **stack_options):
    """The stacking task seen by the two front cameras (see the module docstring)."""
    _check(size, view, supersample=supersample, frames=frames)
    from envs import stack

    env = stack.make(**stack_options)
    layout = "side_by_side" if view == "side_by_side" else "channels"
    return Pixels(env, STACK_CAMERAS, size, layout=layout, include_state=include_state, pool=pool,
                  supersample=supersample, frames=frames)


def make_locomotion_pixels(name: str, size: int = 64, camera: int = 0, include_state: bool = False,
                           action_repeat: int = 0, episode_steps: int = 1000, supersample: int = 1,
                           frames: int = 1):
    """A DM-Control task seen by one camera of its XML (camera 0: the benchmark camera)."""
    _check(size, supersample=supersample, frames=frames)
    from envs import locomotion

    env = locomotion.make_task(name, action_repeat=action_repeat, episode_steps=episode_steps)
    ncam = env.unwrapped.mj_model.ncam
    if not isinstance(camera, int) or not 0 <= camera < ncam:
        raise ValueError(f"camera={camera!r} is not valid; valid cameras for {name}: {', '.join(map(str, range(ncam)))}")
    return Pixels(env, (camera,), size, layout="single", include_state=include_state, supersample=supersample,
                  frames=frames)


class _Factory:
    """A registry factory whose signature is its own options plus the underlying env's.

    The underlying signature is read lazily, so importing this module never
    imports the stacking task.
    """

    def __init__(self, fn, underlying, fixed=()):
        self._fn, self._underlying, self._fixed = fn, underlying, dict(fixed)
        self.__name__ = fn.__name__
        self.__doc__ = fn.__doc__

    @property
    def __signature__(self):
        own = [p for p in inspect.signature(self._fn).parameters.values()
               if p.kind is p.POSITIONAL_OR_KEYWORD and p.name not in self._fixed]
        names = {p.name for p in own}
        extra = [p.replace(kind=p.KEYWORD_ONLY) for p in inspect.signature(self._underlying()).parameters.values()
                 if p.name not in names and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
        return inspect.Signature(own + extra)

    def __call__(self, **options):
        return self._fn(**self._fixed, **options)

    @property
    def option_docs(self) -> dict:
        """OPTION_DOCS of this module for the options of its own, the underlying env's for the rest."""
        own = set(inspect.signature(self._fn).parameters)
        underlying = getattr(inspect.getmodule(self._underlying()), "OPTION_DOCS", {})
        return {**underlying, **{k: v for k, v in OPTION_DOCS.items() if k in own}}


def _stack_make():
    from envs import stack

    return stack.make


def _no_options():
    return lambda: None


FACTORIES = {
    "stack_pixels": _Factory(make_stack_pixels, _stack_make),
    **{f"{name}_pixels": _Factory(make_locomotion_pixels, _no_options, fixed={"name": name})
       for name in ("cartpole_swingup", "cheetah_run", "walker_walk")},
}
