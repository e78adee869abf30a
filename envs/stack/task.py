"""The stacking task: reset, step, observation, staged reward, success.

Physics settings (see `StackEnv.__init__`): timestep 0.01 s, 5 substeps per
0.05 s control step, semi-implicit Euler with explicit damping, Newton solver
with few iterations, pyramidal friction cones. Reasons are in the package
docstring (envs/stack/__init__.py).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs.core import State
from envs.stack import layout as L
from envs.stack import scene
from envs.stack.scene import CONTROL_DT, MAX_SPEED, MAX_YAW_RATE
from envs.stack.shapes import TRIPLETS

# Targets stay within this of the TCP (2 cm) and the wrist (0.2 rad): no wind-up when blocked.
TARGET_LEAD = np.array([0.02, 0.02, 0.02, 0.2], np.float32)
FINGER_STEP = 0.005  # m per finger per control step (0.1 m/s); 85 mm open -> closed in 8.5 steps
TOUCH_DIST = 1e-3  # m; geoms closer than this count as touching


def _near(dist, bound, margin):
    """1 inside `bound`, then a Gaussian tail that is 0.1 at `bound + margin`."""
    excess = jnp.maximum(dist - bound, 0.0) / margin
    return jnp.exp(-math.log(10.0) * excess**2)


def _quat_to_mat(q):
    w, x, y, z = q
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


class StackEnv:
    """One un-batched stacking env (no time limit or auto-reset; see envs.core.wrap)."""

    def __init__(self, triplet: int = 1, sparse: bool = False, timestep: float = 0.01,
                 solver_iterations: int = 4, ls_iterations: int = 6, cone: str = "pyramidal",
                 impratio: float = 1.0, pad_solimp: str = "0.99 0.995 0.001 0.5 2",
                 integrator: str = "Euler"):
        """Physics arguments are for experiments; `envs.stack.make` uses the defaults."""
        self.triplet = triplet
        self.sparse = sparse
        self.shapes = TRIPLETS[triplet]
        xml = scene.build_mjcf(self.shapes, timestep, solver_iterations, ls_iterations, cone, impratio, pad_solimp, integrator)
        self.mj_model = mujoco.MjModel.from_xml_string(xml)
        self.mjx_model = mjx.put_model(self.mj_model, impl="jax")
        self.n_substeps = int(round(CONTROL_DT / timestep))
        if abs(self.n_substeps * timestep - CONTROL_DT) > 1e-9:
            raise ValueError(f"timestep={timestep} does not divide the control period {CONTROL_DT}")
        self.dt = CONTROL_DT

        m = self.mj_model
        gid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)
        self._geom = {n: gid(n) for n in ("table", "pad_left", "pad_right", *scene.OBJECTS)}
        self._geom["red_grip"] = gid(scene.grip_geom_name("red", self.shapes.red))
        self._half = np.array([s.half_extents for s in self.shapes.shapes], np.float32)  # [3, 3]
        self._radius = np.array([s.radius for s in self.shapes.shapes], np.float32)
        self._lo = np.concatenate([scene.WORKSPACE_LO, [-scene.YAW_LIMIT]]).astype(np.float32)
        self._hi = np.concatenate([scene.WORKSPACE_HI, [scene.YAW_LIMIT]]).astype(np.float32)

    # ------------------------------------------------------------------ contract
    @property
    def observation_size(self) -> int:
        return L.OBS_SIZE

    @property
    def action_size(self) -> int:
        return 5

    @property
    def unwrapped(self):
        return self

    def reset(self, key) -> State:
        k_slot, k_jit, k_yaw, k_grip, k_gyaw = jax.random.split(key, 5)
        # Each object gets its own quadrant of the workspace, jittered as far as
        # its footprint allows, so objects never start overlapping.
        quadrants = jnp.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], jnp.float32) * 0.0625
        slots = quadrants[jax.random.permutation(k_slot, 4)[:3]]
        jitter = np.clip(0.0625 - self._radius - 0.003, 0.0, 0.02)[:, None]
        xy = slots + jax.random.uniform(k_jit, (3, 2), minval=-1.0, maxval=1.0) * jitter
        # Upright on the base face at a random yaw: at rest from the start, so
        # reset needs no settling simulation (which auto-reset would pay for in
        # every vmapped step, since lax.cond becomes a select).
        yaw = jax.random.uniform(k_yaw, (3,), minval=-math.pi, maxval=math.pi)
        z = jnp.asarray(self._half[:, 2] + 2e-4)
        quat = jnp.stack([jnp.cos(yaw / 2), 0 * yaw, 0 * yaw, jnp.sin(yaw / 2)], -1)
        obj_qpos = jnp.concatenate([xy, z[:, None], quat], -1).reshape(-1)  # [21]

        grip_lo = jnp.array([-0.1, -0.1, 0.12])
        grip_hi = jnp.array([0.1, 0.1, 0.2])
        tcp = jax.random.uniform(k_grip, (3,), minval=grip_lo, maxval=grip_hi)
        gyaw = jax.random.uniform(k_gyaw, (1,), minval=-math.pi / 2, maxval=math.pi / 2)
        fingers = jnp.full((2,), scene.FINGER_MAX)
        qpos = jnp.concatenate([tcp, gyaw, fingers, obj_qpos])

        data = mjx.make_data(self.mjx_model)
        data = data.replace(qpos=qpos, ctrl=jnp.concatenate([tcp, gyaw, fingers]))
        data = mjx.kinematics(self.mjx_model, data)  # geom poses for cameras; no collision needed
        metrics = {k: jnp.zeros((), jnp.float32) for k in L.METRICS}
        return State(data=data, obs=self._obs(data), reward=jnp.zeros(()), done=jnp.zeros(()),
                     metrics=metrics, info={})

    def step(self, state: State, action) -> State:
        data = state.data
        action = jnp.clip(action, -1.0, 1.0)
        rate = jnp.array([MAX_SPEED, MAX_SPEED, MAX_SPEED, MAX_YAW_RATE]) * CONTROL_DT
        current = data.qpos[:4]
        target = data.ctrl[:4] + action[:4] * rate
        target = jnp.clip(target, current - TARGET_LEAD, current + TARGET_LEAD)
        target = jnp.clip(target, self._lo, self._hi)
        finger = (1.0 - action[4]) * 0.5 * scene.FINGER_MAX  # +1 closes, -1 opens fully
        # Slew-rate limit: fingers move at most FINGER_STEP per control step, so they meet an object gently.
        finger = data.ctrl[4] + jnp.clip(finger - data.ctrl[4], -FINGER_STEP, FINGER_STEP)
        data = data.replace(ctrl=jnp.concatenate([target, jnp.stack([finger, finger])]))

        data = jax.lax.fori_loop(0, self.n_substeps, lambda _, d: mjx.step(self.mjx_model, d), data)

        terms = self._terms(data)
        reward = terms["success"] if self.sparse else terms["staged"]
        metrics = {k: terms[k].astype(jnp.float32) for k in L.METRICS}
        return state.replace(data=data, obs=self._obs(data), reward=reward.astype(jnp.float32),
                             done=jnp.zeros(()), metrics=metrics)

    # ------------------------------------------------------------------ helpers
    def _obs(self, data):
        qpos, qvel = data.qpos, data.qvel
        tcp, yaw = qpos[0:3], qpos[3]
        opening = qpos[4] + qpos[5]
        objs = []
        for i in range(3):
            p = qpos[6 + 7 * i: 9 + 7 * i]
            q = qpos[9 + 7 * i: 13 + 7 * i]
            q = q * jnp.where(q[0] < 0, -1.0, 1.0)  # canonical sign
            v = qvel[6 + 6 * i: 12 + 6 * i]
            objs.append(jnp.concatenate([p, q, v]))
        red, blue = qpos[6:9], qpos[20:23]
        obs = jnp.concatenate([
            tcp, jnp.stack([jnp.sin(yaw), jnp.cos(yaw), opening]), *objs,
            red - tcp, blue - red, jnp.asarray(self._half).reshape(-1),
        ])
        return obs.astype(jnp.float32)

    def _touching(self, data, a: str, b: str):
        contact = data._impl.contact if hasattr(data, "_impl") else data.contact
        ga, gb = self._geom[a], self._geom[b]
        g = contact.geom
        hit = ((g[:, 0] == ga) & (g[:, 1] == gb)) | ((g[:, 0] == gb) & (g[:, 1] == ga))
        return jnp.any(hit & (contact.dist < TOUCH_DIST))

    def _terms(self, data):
        qpos = data.qpos
        tcp = qpos[0:3]
        red, blue = qpos[6:9], qpos[20:23]
        red_mat = _quat_to_mat(qpos[9:13])
        half = self._half
        touch = {k: self._touching(data, *k.split("-")) for k in
                 ("pad_left-red_grip", "pad_right-red_grip", "red-blue", "table-red")}
        grasped = touch["pad_left-red_grip"] & touch["pad_right-red_grip"]
        touch_gripper = touch["pad_left-red_grip"] | touch["pad_right-red_grip"]
        red_blue_xy = jnp.linalg.norm(red[:2] - blue[:2])
        # Lowest point of red (any orientation) from its bounding box corners.
        red_bottom = red[2] - jnp.abs(red_mat[2]) @ half[0]
        blue_top = blue[2] + half[2, 2]
        lifted = red_bottom - 0.002  # height above the table

        success = ((red_blue_xy < 0.05) & (red[2] - blue[2] > 0.02) & touch["red-blue"]
                   & ~touch["table-red"] & ~touch_gripper)
        stacked_geom = (red_blue_xy < 0.05) & (red[2] - blue[2] > 0.02) & touch["red-blue"] & ~touch["table-red"]

        reach = _near(jnp.linalg.norm(red - tcp), 0.01, 0.25)  # wide: some signal from anywhere in the workspace
        r0 = 0.5 * reach + 0.5 * grasped
        r1 = grasped * jnp.clip(lifted / 0.05, 0.0, 1.0)
        hover_height = red_bottom - (blue_top + 0.02)
        r2 = grasped * (red_bottom > blue_top + 0.003) * _near(red_blue_xy, 0.01, 0.1) * _near(jnp.abs(hover_height), 0.01, 0.05)
        r3 = stacked_geom * _near(red_blue_xy, 0.01, 0.04)
        r4 = success * jnp.clip((jnp.linalg.norm(tcp - red) - 0.02) / 0.08, 0.0, 1.0)
        r = jnp.stack([r0, r1, r2, r3, r4]).astype(jnp.float32)
        active = r > 0.01
        stage = jnp.max(jnp.where(active, jnp.arange(5), -1))
        staged = jnp.where(stage >= 0, (stage + r[jnp.maximum(stage, 0)]) / 5.0, 0.0)
        return {
            "staged": staged, "success": success.astype(jnp.float32), "stage": jnp.maximum(stage, 0).astype(jnp.float32),
            "grasped": grasped.astype(jnp.float32), "red_blue_xy": red_blue_xy,
            "red_height": lifted,
        }
