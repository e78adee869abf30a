"""The ray-cast camera against native MuJoCo's ray caster, and the pixel-observation envs."""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import envs
from envs.camera import Renderer

# Every supported geom type, a textured plane, and geoms that must stay invisible
# (group 3, alpha 0). Contacts are off: MJX lacks some of these pairs and poses are set directly.
SCENE = """
<mujoco>
  <default><geom contype="0" conaffinity="0"/></default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".1 .2 .3" rgb2=".2 .3 .4" width="64" height="64"/>
    <material name="grid" texture="grid" texrepeat="2 2" texuniform="true"/>
    <material name="red" rgba="0.8 0.1 0.1 1"/>
    <mesh name="tetra" vertex="0 0 0  0.12 0 0  0 0.12 0  0 0 0.12"/>
    <mesh name="prism" vertex="-.05 -.05 -.04  .05 -.05 -.04  0 .06 -.04  -.05 -.05 .04  .05 -.05 .04  0 .06 .04"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1" material="grid"/>
    <camera name="front" pos="0 -1.2 0.6" xyaxes="1 0 0 0 0.45 0.9" fovy="50"/>
    <camera name="top" pos="0 0 1.6" xyaxes="1 0 0 0 1 0"/>
    <body><freejoint/><geom type="box" size=".06 .04 .05" material="red"/></body>
    <body><freejoint/><geom type="sphere" size=".06" rgba="0 .8 0 1"/></body>
    <body><freejoint/><geom type="capsule" size=".03 .07" rgba="0 0 .8 1"/></body>
    <body><freejoint/><geom type="ellipsoid" size=".07 .04 .03" rgba=".8 .8 0 1"/></body>
    <body><freejoint/><geom type="mesh" mesh="tetra" rgba=".8 0 .8 1"/></body>
    <body><freejoint/><geom type="mesh" mesh="prism" rgba="0 .8 .8 1"/></body>
    <body><freejoint/><geom type="cylinder" size=".04 .05" rgba=".9 .5 .1 1"/>
      <geom type="box" size=".1 .1 .1" group="3" rgba="1 1 1 1"/>
      <geom type="sphere" size=".1" rgba="1 1 1 0"/></body>
  </worldbody>
</mujoco>
"""
SMALL_SCENE = """
<mujoco>
  <worldbody>
    <geom type="plane" size="1 1 0.1" rgba=".3 .4 .5 1"/>
    <camera name="front" pos="0 -1.2 0.6" xyaxes="1 0 0 0 0.45 0.9"/>
    <camera name="top" pos="0 0 1.6" xyaxes="1 0 0 0 1 0"/>
    <body pos="-0.2 0 0.1"><freejoint/><geom type="box" size=".06 .04 .05" rgba=".8 .1 .1 1"/></body>
    <body pos="0.2 0 0.1"><freejoint/><geom type="box" size=".05 .05 .05" rgba=".1 .8 .1 1"/></body>
  </worldbody>
</mujoco>
"""
GEOMGROUP = np.array([1, 1, 1, 0, 0, 0], np.uint8)


@functools.lru_cache(maxsize=None)
def _render_fn(renderer: Renderer, camera, height, width):
    return jax.jit(lambda data: renderer.render(data, camera, height, width))


def _agreement(renderer: Renderer, data, camera, height, width):
    """(fraction of pixels whose geom id matches mj_ray, max depth error where both hit, hit fraction)."""
    m = renderer.mj_model
    d = mujoco.MjData(m)
    d.geom_xpos[:] = np.asarray(data.geom_xpos)
    d.geom_xmat[:] = np.asarray(data.geom_xmat).reshape(-1, 9)
    frame = _render_fn(renderer, camera, height, width)(data)
    origin, dirs = renderer.rays(data, camera, height, width)
    origin = np.asarray(origin, np.float64)
    geomid = np.zeros(1, np.int32)
    ids, dist = [], []
    for vec in np.asarray(dirs, np.float64).reshape(-1, 3):
        dist.append(mujoco.mj_ray(m, d, origin, vec, GEOMGROUP, 1, -1, geomid))
        ids.append(int(geomid[0]))
    ids, dist = np.array(ids), np.array(dist)
    seg = np.asarray(frame.segmentation).ravel()
    depth = np.asarray(frame.depth).ravel()
    same = seg == ids
    both = same & (seg >= 0)
    err = float(np.abs(depth[both] - dist[both]).max()) if both.any() else 0.0
    return float(same.mean()), err, float((seg >= 0).mean())


def _leaf_specs(tree):
    """(path, shape, dtype, weak_type) of every leaf: equal for a valid lax.scan carry."""
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return [(jax.tree_util.keystr(k), x.shape, x.dtype, getattr(x, "weak_type", False)) for k, x in leaves]


def _random_data(m, rng, free_joint_box=((-0.35, 0.35), (-0.35, 0.35), (0.0, 0.25)), scale=0.4):
    """An mjx.Data at a random pose, computed by native MuJoCo (no MJX compile)."""
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    for j in range(m.njnt):
        a = m.jnt_qposadr[j]
        if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            d.qpos[a: a + 3] = [rng.uniform(*lim) for lim in free_joint_box]
            q = rng.normal(size=4)
            d.qpos[a + 3: a + 7] = q / np.linalg.norm(q)
        elif m.jnt_type[j] in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
            d.qpos[a] += rng.normal() * scale
    mujoco.mj_forward(m, d)
    return mjx.put_data(m, d)


def test_every_geom_type_matches_mj_ray():
    m = mujoco.MjModel.from_xml_string(SCENE)
    renderer = Renderer(m)
    assert {g.type for g in renderer.groups} == {0, 2, 3, 4, 5, 6, 7}  # all seven types, traced separately
    hidden = {g for g in range(m.ngeom) if m.geom_group[g] == 3 or m.geom_rgba[g, 3] == 0}
    assert hidden and not hidden & {int(i) for g in renderer.groups for i in g.ids}
    rng = np.random.default_rng(0)
    for _ in range(3):
        data = _random_data(m, rng)
        for camera in ("front", "top"):
            agree, err, hit = _agreement(renderer, data, camera, 48, 64)
            assert agree >= 0.99, (camera, agree)
            assert err < 1e-3, (camera, err)
            assert hit > 0.5


@pytest.mark.parametrize("task", ["CartpoleSwingup", "CheetahRun", "WalkerWalk"])
def test_locomotion_scene_matches_mj_ray(task):
    from mujoco_playground import registry

    m = registry.load(task, config_overrides={"impl": "jax"}).mj_model
    renderer = Renderer(m)
    rng = np.random.default_rng(1)
    for _ in range(2):
        data = _random_data(m, rng)
        agree, err, hit = _agreement(renderer, data, 0, 48, 64)
        assert agree >= 0.99 and err < 1e-3, (task, agree, err)
        assert hit > 0.1


@pytest.mark.parametrize("triplet", [1, 2])  # boxes; convex meshes
def test_stack_scene_matches_mj_ray(triplet):
    env = envs.make("stack_pixels", triplet=triplet)
    stack = env.unwrapped
    renderer = env.renderer
    assert {renderer.mj_model.camera(c).name for c in env.cameras} == {"front_left", "front_right"}
    # The task's own random initial states, and random poses of gripper and objects
    # (tumbled, lifted, overlapping) to cover more silhouettes.
    reset = jax.jit(lambda k: mjx.camlight(stack.mjx_model, stack.reset(k).data))
    states = [reset(jax.random.PRNGKey(i)) for i in range(2)]
    rng = np.random.default_rng(4)
    states += [_random_data(renderer.mj_model, rng, ((-0.12, 0.12), (-0.12, 0.12), (0.02, 0.15)), scale=0.05)
               for _ in range(2)]
    for data in states:
        for camera in env.cameras:
            agree, err, hit = _agreement(renderer, data, camera, 64, 64)
            assert agree >= 0.99 and err < 1e-3, (camera, agree, err)
            assert hit > 0.5


def test_stack_pixels_obs_after_reset_and_step():
    env = envs.make("stack_pixels", include_state=True)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    first = jax.eval_shape(jax.vmap(env.reset), keys)
    nxt = jax.eval_shape(jax.vmap(env.step), first, jax.ShapeDtypeStruct((2, env.action_size), jnp.float32))
    assert jax.tree.structure(first.obs) == jax.tree.structure(nxt.obs)
    assert _leaf_specs(first) == _leaf_specs(nxt)
    assert first.obs["pixels"].shape == (2, 64, 64, 3) and first.obs["pixels"].dtype == jnp.uint8
    assert first.obs["state"].dtype == jnp.float32
    assert envs.spec(env).has_pixels
    stacked = envs.make("stack_pixels", view="channels")
    assert jax.eval_shape(stacked.reset, keys[0]).obs["pixels"].shape == (64, 64, 6)
    assert stacked.observation_size == {"pixels": (64, 64, 6)}


class _Shuffle:
    """A physics-free env over the test scene: actions move the bodies' geoms, 5 steps an episode.

    It exercises the pixel wrapper inside the standard wrappers (action repeat,
    time limit, auto-reset) without compiling MJX physics.
    """

    action_size = 3

    def __init__(self):
        self.mj_model = mujoco.MjModel.from_xml_string(SMALL_SCENE)
        self._data = _random_data(self.mj_model, np.random.default_rng(2))

    def reset(self, key):
        shift = jax.random.uniform(key, (3,), minval=-0.1, maxval=0.1)
        return self._state(shift, jnp.zeros(()))

    def step(self, state, action):
        nxt = self._state(state.obs + 0.05 * jnp.clip(action, -1.0, 1.0), jnp.ones(()))
        return nxt.replace(info=state.info)  # wrappers keep their bookkeeping in info

    def _state(self, shift, reward):
        dynamic = jnp.asarray(self.mj_model.geom_bodyid > 0)[:, None]
        data = self._data.replace(geom_xpos=self._data.geom_xpos + jnp.where(dynamic, shift, 0.0))
        zero = jnp.zeros(())
        return envs.State(data=data, obs=shift.astype(jnp.float32), reward=reward, done=zero, metrics={}, info={})


def test_pixels_wrapper_is_a_scan_carry():
    from envs import core
    from envs.pixels import Pixels

    inner = core.wrap(_Shuffle(), episode_length=5, action_repeat=2)
    no_state = Pixels(inner, ("front",), 16)
    assert set(jax.eval_shape(no_state.reset, jax.random.PRNGKey(0)).obs) == {"pixels"}
    env = Pixels(inner, ("top",), 24, include_state=True)

    def rollout(key):
        def body(s, k):
            s = env.step(s, jax.random.uniform(k, (3,), minval=-1.0, maxval=1.0))
            return s, s
        first = env.reset(key)
        last, states = jax.lax.scan(body, first, jax.random.split(key, 8))
        return first, last, states

    first, last, states = jax.jit(jax.vmap(rollout))(jax.random.split(jax.random.PRNGKey(0), 3))
    assert _leaf_specs(first) == _leaf_specs(last)  # reset and step give identical pytrees
    assert first.obs["pixels"].shape == (3, 24, 24, 3) and first.obs["pixels"].dtype == jnp.uint8
    assert first.obs["state"].shape == (3, 3) and first.obs["state"].dtype == jnp.float32
    assert env.observation_size == {"pixels": (24, 24, 3), "state": (3,)}
    pixels = np.asarray(states.obs["pixels"])  # [B, T, H, W, 3]
    assert np.any(pixels[:, 1] != pixels[:, 2])  # frames follow the moving geoms
    assert np.asarray(states.info["first"])[:, 5].all()  # step 6 is an auto-reset ...
    # ... and every observation, auto-reset ones included, is the render of its own state.data.
    data = jax.tree.map(lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:]), states.data)
    again = jax.jit(jax.vmap(env.render))(data)
    diff = np.abs(np.asarray(again).reshape(pixels.shape).astype(int) - pixels)
    assert diff.max() <= 1  # equal up to float rounding of differently fused programs


def test_frames_stack_the_last_images_and_restart_with_each_episode():
    # frames=3: each observation is the last three images, oldest first, the newest the frames=1 render of the
    # same state; an episode's first observation (the reset and every auto-reset) repeats its image. The same
    # through `step` and through the batched `step_batch` the training program uses.
    from envs import core
    from envs.pixels import Pixels

    inner = core.wrap(_Shuffle(), episode_length=4)
    one, three = Pixels(inner, ("front",), 12), Pixels(inner, ("front",), 12, frames=3)
    assert three.observation_size == {"pixels": (12, 12, 9)}
    actions = jax.random.uniform(jax.random.PRNGKey(1), (10, 2, 3), minval=-1.0, maxval=1.0)

    def rollout(env, batched):
        def body(s, a):
            s = env.step_batch(s, a) if batched else jax.vmap(env.step)(s, a)
            return s, s
        first = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
        _, states = jax.lax.scan(body, first, actions)
        return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, states)

    images = np.asarray(jax.jit(lambda: rollout(one, True))().obs["pixels"])  # [T, B, H, W, 3]
    for batched in (False, True):
        states = jax.jit(lambda: rollout(three, batched))()
        stacked, first = np.asarray(states.obs["pixels"]), np.asarray(states.info["first"]) > 0
        assert first[0].all() and first[5].all() and not first[1:5].any()  # the auto-reset at step 5
        assert np.abs(stacked[..., 6:].astype(int) - images).max() <= 1
        for t in range(len(stacked)):
            for b in range(2):
                if first[t, b]:
                    expected = np.concatenate([stacked[t, b, ..., 6:]] * 3, -1)
                else:
                    expected = np.concatenate([stacked[t - 1, b, ..., 3:], stacked[t, b, ..., 6:]], -1)
                np.testing.assert_array_equal(stacked[t, b], expected)
        assert np.any(stacked[3, :, ..., :3] != stacked[3, :, ..., 6:])  # the frames differ as the bodies move


def test_video_of_an_episode(tmp_path):
    import imageio

    from envs.video import write_video

    env = _Shuffle()
    states = [env.reset(jax.random.PRNGKey(i)) for i in range(3)]
    path = write_video(tmp_path / "episode.mp4", env, states, fps=10, cameras=("front", "top"), height=24, width=32)
    assert path.exists() and path.suffix in (".mp4", ".gif")  # GIF where no ffmpeg encoder is installed
    frames = imageio.mimread(path)
    assert len(frames) == 3 and frames[0].shape[:2] == (24, 64)  # two cameras side by side


def test_the_video_of_a_pixel_agent_shows_its_input_beside_the_cameras(tmp_path):
    # jaxrl_stack.video.record on a pixel env: the rendered camera, then the 8 x 8 observation the agent acted
    # on at each step, scaled to the video's 16 rows; the frames follow the episode (6 states, 5 steps).
    import imageio

    from envs import core
    from envs.pixels import Pixels
    from jaxrl_stack import agents
    from jaxrl_stack.video import episode_states, record

    env = Pixels(core.wrap(_Shuffle(), episode_length=5), ("front",), 8)
    module = agents.get("random")
    agent_state = module.init(jax.random.PRNGKey(0), envs.spec(env), module.Config())
    path, score = record(env, module, agent_state, tmp_path, size=16)
    frames = np.asarray(imageio.mimread(path))
    width = 16 * 4 // 3 + 16
    assert frames.shape[:2] == (6, 16) and frames.shape[2] in (width, width // 2 * 2)  # MP4 crops to even sides
    states = episode_states(env, module, agent_state)
    pixels = np.asarray(states.obs["pixels"])
    assert score["return"] == pytest.approx(float(np.sum(np.asarray(states.reward)[1:]))) and "success" not in score
    other = episode_states(env, module, agent_state, seed=1)  # another seed, another start
    assert np.abs(np.asarray(other.obs["pixels"][0]).astype(int) - pixels[0]).max() > 0
    panel = frames[:, :, 16 * 4 // 3:].astype(int)
    expected = np.repeat(np.repeat(pixels, 2, 1), 2, 2).astype(int)[:, :, : panel.shape[2]]
    assert np.abs(panel - expected).mean() < 8  # up to the GIF palette's or the MP4 codec's rounding
    assert np.abs(panel[0] - panel[-1]).max() > 0  # the input changes as the bodies move


def test_observation_panel_shows_the_agents_input_at_the_video_height():
    from envs.video import observation_panel

    pixels = np.random.default_rng(0).integers(0, 256, (2, 4, 4, 6), dtype=np.uint8)  # two cameras on channels
    panel = observation_panel(pixels, 12)
    assert panel.shape == (2, 12, 24, 3)
    expected = np.repeat(np.repeat(np.concatenate([pixels[..., :3], pixels[..., 3:]], axis=2), 3, 1), 3, 2)
    np.testing.assert_array_equal(panel, expected)
    grey = observation_panel(pixels[..., :1], 4)
    np.testing.assert_array_equal(grey, np.repeat(pixels[..., :1], 3, -1))
    assert observation_panel(pixels[:, :, :2, :3], 8).shape == (2, 8, 4, 3)  # the aspect ratio kept


def test_options_are_validated():
    with pytest.raises(ValueError, match="view='stereo'"):
        envs.make("stack_pixels", view="stereo")
    with pytest.raises(ValueError, match="even"):
        envs.make("stack_pixels", size=33)
    with pytest.raises(ValueError, match="size"):
        envs.make("cheetah_run_pixels", size=3)
    with pytest.raises(ValueError, match="camera"):
        envs.make("walker_walk_pixels", camera=7)
    with pytest.raises(ValueError, match=r"supersample=0 is not valid; valid: 1, 2, 3, 4"):
        envs.make("cheetah_run_pixels", supersample=0)
    with pytest.raises(ValueError, match=r"frames=0 is not valid; valid: 1 to 8"):
        envs.make("stack_pixels", frames=0)
    assert envs.options("cartpole_swingup_pixels")["size"] == 64


def test_supersampling_averages_rays_and_comes_closer_to_a_finer_image():
    """supersample=k: k x k rays per pixel, averaged; nearer a 4 x 4-ray image than one ray per pixel is.

    On the physics-free test scene (its pose drawn by native MuJoCo), so that only the camera compiles."""
    from envs import core
    from envs.pixels import Pixels

    shuffle = core.wrap(_Shuffle(), episode_length=5)
    data = shuffle.reset(jax.random.PRNGKey(0)).data

    def render(*args, **kw):
        return np.asarray(jax.jit(Pixels(shuffle, *args, **kw).render)(data))

    images = {}
    for k in (1, 2, 4):
        pixels = render(("front",), 16, supersample=k)
        assert pixels.shape == (16, 16, 3) and pixels.dtype == np.uint8
        images[k] = pixels.astype(np.float64)
    one, two = np.abs(images[1] - images[4]).mean(), np.abs(images[2] - images[4]).mean()
    assert two < 0.8 * one, (one, two)
    # The pooled image is the rounded block mean of the one-ray image at k times the size; side by side,
    # of the cameras' square images at k times the size, next to each other (blocks of k x 2k rays).
    want = np.round(images[1].reshape(8, 2, 8, 2, 3).mean((1, 3))).astype(np.uint8)
    np.testing.assert_array_equal(render(("front",), 8, supersample=2), want)
    both = render(("front", "top"), 16, layout="channels").astype(np.float64)  # [16, 16, 6]
    wide = np.concatenate([both[..., :3], both[..., 3:]], axis=1)  # [16, 32, 3]
    want = np.round(wide.reshape(8, 2, 8, 4, 3).mean((1, 3))).astype(np.uint8)
    np.testing.assert_array_equal(render(("front", "top"), 8, layout="side_by_side", supersample=2), want)
    # The env option reaches the pixel wrapper, and every stacking view keeps its shape.
    for view, channels in (("side_by_side", 3), ("channels", 6)):
        env = envs.make("stack_pixels", size=16, view=view, supersample=2)
        assert env.supersample == 2 and env.layout == view
        assert jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs["pixels"].shape == (16, 16, channels)
    flat = envs.make("stack_pixels", size=16, pool=False, supersample=2)
    assert jax.eval_shape(flat.reset, jax.random.PRNGKey(0)).obs["pixels"].shape == (16, 16, 3)
