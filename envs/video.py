"""Videos of episodes, rendered by the same ray-cast camera as the pixel observations.

    frames = render_frames(env, states, cameras=("front_left", "front_right"))
    path = write_video("episode.mp4", env, states)  # real-time fps by default

`states` is an episode as a list of `State`s or `mjx.Data`s, or one stacked
pytree of either with a leading time axis (what a `lax.scan` returns). MP4 is
written when an ffmpeg encoder is available to imageio (the `imageio-ffmpeg`
package or `ffmpeg` on PATH); otherwise a GIF is written next to the requested
path (same name, suffix .gif). The path actually written is returned.
"""
from __future__ import annotations

import pathlib
import shutil

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from envs.camera import Renderer

_CHUNK = 32  # frames rendered per compiled call (the last chunk is padded: one compile)


def _stack(trees):
    """A list of equal pytrees as one pytree of numpy arrays with a leading time axis."""
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *trees)


def _stacked_data(states):
    if isinstance(states, (list, tuple)):
        return jax.device_put(_stack([getattr(s, "data", s) for s in states]))
    return getattr(states, "data", states)  # a State's physics, or already mjx.Data


def render_frames(env, states, cameras=None, height: int = 240, width: int | None = None,
                  renderer: Renderer | None = None) -> np.ndarray:
    """uint8 [T, height, width, 3]; several cameras are placed side by side.

    `env` is any registered env (or its unwrapped model owner: anything with
    `unwrapped.mj_model`); `cameras` defaults to the pixel env's cameras, else
    camera 0; `width` defaults to height * 4 / 3 per camera.
    """
    base = getattr(env, "unwrapped", env)
    renderer = renderer or getattr(env, "renderer", None) or Renderer(base.mj_model)
    if cameras is None:
        cameras = getattr(env, "cameras", (0,))
    if isinstance(cameras, (str, int)):
        cameras = (cameras,)
    cameras = tuple(renderer.camera_id(c) for c in cameras)
    width = width or (height * 4 // 3)
    mjx_model = getattr(base, "mjx_model", None)

    def one(data):
        if mjx_model is not None:  # resets may leave the camera poses uncomputed
            data = mjx.camlight(mjx_model, data)
        return jnp.concatenate([renderer.render(data, c, height, width).rgb for c in cameras], axis=1)

    # The whole episode goes in and each chunk is gathered inside the compiled call
    # (eager indexing would compile one tiny program per field).
    render = jax.jit(lambda data, idx: jax.vmap(one)(jax.tree.map(lambda x: x[idx], data)))
    data = _stacked_data(states)
    num = jax.tree.leaves(data)[0].shape[0]
    out = []
    for start in range(0, num, _CHUNK):
        idx = np.minimum(np.arange(start, start + _CHUNK), num - 1)
        out.append(np.asarray(render(data, idx))[: num - start])
    return np.concatenate(out)


def has_mp4_encoder() -> bool:
    try:
        import imageio_ffmpeg  # noqa: F401

        return True
    except ImportError:
        return shutil.which("ffmpeg") is not None


def episode_fps(env) -> float:
    """Frames per second of real time when one frame is stored per agent step."""
    dt = getattr(getattr(env, "unwrapped", env), "dt", 0.05)
    return 1.0 / (float(dt) * int(getattr(env, "action_repeat", 1)))


def observation_panel(pixels, height: int) -> np.ndarray:
    """A pixel agent's own input [T, h, w, C] (uint8) as frames [T, height, ..., 3], scaled by nearest
    neighbour: C = 3 as it is, C = 6 (two cameras on the channel axis) side by side, C = 1 as grey."""
    pixels = np.asarray(pixels)
    if pixels.shape[-1] == 1:
        pixels = np.repeat(pixels, 3, axis=-1)
    elif pixels.shape[-1] % 3 == 0 and pixels.shape[-1] > 3:
        pixels = np.concatenate(np.split(pixels, pixels.shape[-1] // 3, axis=-1), axis=2)
    h, w = pixels.shape[1:3]
    width = max(1, round(w * height / h))
    return pixels[:, np.arange(height) * h // height][:, :, np.arange(width) * w // width]


def write_frames(path, frames, fps: float) -> pathlib.Path:
    """Writes uint8 frames [T, H, W, 3] as MP4, or GIF without an encoder; returns the path written."""
    import imageio

    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".mp4" and has_mp4_encoder():
        even = frames[:, : frames.shape[1] // 2 * 2, : frames.shape[2] // 2 * 2]  # H.264 needs even sides
        imageio.mimwrite(path, list(even), fps=fps, macro_block_size=1)
        return path
    path = path.with_suffix(".gif")
    imageio.mimwrite(path, list(frames), duration=1000.0 / fps, loop=0)
    return path


def write_video(path, env, states, fps: float | None = None, cameras=None, height: int = 240,
                width: int | None = None, observations: bool = False) -> pathlib.Path:
    """Renders `states` (see render_frames) and writes MP4, or GIF without an encoder; returns the path.

    `fps` defaults to real time (`episode_fps(env)`). With `observations`, the states' own pixel
    observations (`state.obs["pixels"]`, what a pixel agent read at each step) follow the rendered
    cameras on the right, scaled to the same height (observation_panel).
    """
    fps = fps or episode_fps(env)
    frames = render_frames(env, states, cameras=cameras, height=height, width=width)
    if observations:
        obs = _stack([s.obs for s in states]) if isinstance(states, (list, tuple)) else states.obs
        frames = np.concatenate([frames, observation_panel(obs["pixels"], frames.shape[1])], axis=2)
    return write_frames(path, frames, fps)
