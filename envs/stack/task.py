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
from envs.stack.mixture import Mixture
from envs.stack.scene import CONTROL_DT, MAX_SPEED, MAX_YAW_RATE
from envs.stack.shapes import TRIPLETS

# Targets stay within this of the TCP (2 cm) and the wrist (0.2 rad): no wind-up when blocked.
TARGET_LEAD = np.array([0.02, 0.02, 0.02, 0.2], np.float32)
FINGER_STEP = 0.005  # m per finger per control step (0.1 m/s); 85 mm open -> closed in 8.5 steps
TOUCH_DIST = 1e-3  # m; geoms closer than this count as touching
# m between each pad and red's grasp face at a pregrasp start: wide enough to close on red, narrow enough that
# the open pads stay clear of the neighbouring quadrants' objects.
PREGRASP_CLEARANCE = 0.007
# m each pad starts inside red's grasp face at a held start: about the depth at which the pad contacts balance
# the closed fingers' squeeze (0.2-0.3 mm), so the contacts act from the first substep (at exactly zero depth
# they do not, and the fingers lunge 2 mm into red while red drops 1 mm).
HELD_DEPTH = 2e-4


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


def triplet_logits(weights, count: int):
    """Log-weights of the `count` triplets an episode draws from, or None for a uniform draw (also when
    every weight is equal, so that equal weights draw as no weights do). `envs.stack.make` checks the weights."""
    if weights is None:
        return None
    w = np.asarray(weights, np.float64).reshape(count)
    if np.all(w == w[0]):
        return None
    with np.errstate(divide="ignore"):
        return np.log(w / w.sum()).astype(np.float32)


def draw_triplet(key, logits, count: int):
    """The index of an episode's triplet: uniform when `logits` is None, else in proportion to exp(logits)."""
    if logits is None:
        return jax.random.randint(key, (), 0, count)
    return jax.random.categorical(key, jnp.asarray(logits)).astype(jnp.int32)


class StackEnv:
    """One un-batched stacking env (no time limit or auto-reset; see envs.core.wrap)."""

    def __init__(self, triplet: int = 1, sparse: bool = False, pregrasp: float = 0.0, held: float = 0.0,
                 above: float = 0.0, fallen: float = 0.0, timestep: float = 0.01, solver_iterations: int = 4,
                 ls_iterations: int = 6,
                 cone: str = "pyramidal", impratio: float = 1.0, pad_solimp: str = "0.99 0.995 0.001 0.5 2", integrator: str = "Euler",
                 triplet_weights=None):
        """Physics arguments are for experiments; `envs.stack.make` uses the defaults.

        triplet 0 draws one of the five triplets per episode (envs.stack.mixture),
        uniformly or, given `triplet_weights` (five non-negative numbers), in
        proportion to them; `pregrasp`, `held`, `above` and `fallen` are the
        probabilities of the curriculum's starts (see `reset`).
        """
        self.triplet = triplet
        self.sparse = sparse
        self.pregrasp = float(pregrasp)
        self.held = float(held)
        self.above = float(above)
        self.fallen = float(fallen)
        physics = (timestep, solver_iterations, ls_iterations, cone, impratio, pad_solimp, integrator)
        # The triplets an episode can draw (info["triplet"] is one of them; its position here indexes the tables).
        self.triplet_ids = tuple(TRIPLETS) if triplet == 0 else (triplet,)
        self.tasks = ("triplet", self.triplet_ids)  # envs.core: success is also reported per drawn triplet
        self.triplet_logits = triplet_logits(triplet_weights, len(self.triplet_ids))
        if triplet == 0:
            self.mixture = Mixture(TRIPLETS, *physics)
            self.mj_model = self.mixture.mj_model
            self.mjx_model = self.mixture.model
            red_grip = "red_grip"
        else:
            self.mixture = None
            self.shapes = TRIPLETS[triplet]
            xml = scene.build_mjcf(self.shapes, *physics)
            self.mj_model = mujoco.MjModel.from_xml_string(xml)
            self.mjx_model = mjx.put_model(self.mj_model, impl="jax")
            red_grip = scene.grip_geom_name("red", self.shapes.red)
        self.n_substeps = int(round(CONTROL_DT / timestep))
        if abs(self.n_substeps * timestep - CONTROL_DT) > 1e-9:
            raise ValueError(f"timestep={timestep} does not divide the control period {CONTROL_DT}")
        self.dt = CONTROL_DT

        m = self.mj_model
        gid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)
        self._geom = {n: gid(n) for n in ("table", "pad_left", "pad_right", *scene.OBJECTS)}
        self._geom["red_grip"] = gid(red_grip)
        shapes = [TRIPLETS[t].shapes for t in self.triplet_ids]
        self._half_all = np.array([[s.half_extents for s in sh] for sh in shapes], np.float32)  # [K, 3, 3]
        self._radius_all = np.array([[s.radius for s in sh] for sh in shapes], np.float32)  # [K, 3]
        # A held red's weight sags the gantry's z position actuator by weight / kp.
        red_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "red")
        z_kp = m.actuator_gainprm[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "z"), 0]
        red_mass = self.mixture.red_mass if self.mixture is not None else np.array([m.body_mass[red_body]])
        self._held_sag_all = (red_mass * -m.opt.gravity[2] / z_kp).astype(np.float32)  # [K] m
        self._lo = np.concatenate([scene.WORKSPACE_LO, [-scene.YAW_LIMIT]]).astype(np.float32)
        self._hi = np.concatenate([scene.WORKSPACE_HI, [scene.YAW_LIMIT]]).astype(np.float32)

    def _model(self, index):
        return self.mjx_model if self.mixture is None else self.mixture.model_for(index)

    def _half(self, index):
        """Half extents [3, 3] of the episode's objects: a constant for one triplet, else a lookup."""
        return self._half_all[0] if self.mixture is None else jnp.asarray(self._half_all)[index]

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
        """A random initial state, at rest (no settling simulation needed).

        Normally the gripper starts 12-20 cm high at a random position and
        yaw, fingers fully open. The curriculum's starts, drawn per episode:
          * pregrasp (probability `self.pregrasp`): the TCP at red's grasp
            point (red's centre, at least the workspace floor), the fingers'
            axis along red's grasp axis, each pad PREGRASP_CLEARANCE from red's
            grasp face: closing the fingers grasps red;
          * held (probability `self.held`): red lifted 1-5 cm above the table
            between the pads, which press HELD_DEPTH into its grasp faces, the
            fingers commanded closed and the gantry's z target above the TCP by
            the sag that red's weight causes: the grasp that closing and
            lifting end in, near its equilibrium;
          * above (probability `self.above`): the same grasp with red over
            blue's centre, its bottom 0.5-2.5 cm above blue's top: what carrying
            red to blue ends in, so that opening the fingers stacks it;
          * fallen (probability `self.fallen`): red on its side, turned a
            quarter turn either way about its grasp axis, which stays
            horizontal so that a grasp from above still closes on its grasp
            faces; the gripper as normally. What an agent that knocks red over
            must recover from (triplet 5's pillar). Red rests on the face its
            bounding box puts down: exact for the box-shaped reds (triplets 1
            and 5); the prisms settle onto a face in their first steps.
        Keys of the triplet and the starts are folded off `key`, so for one
        triplet with every probability 0 a key gives the same state as before
        the curriculum existed.
        """
        k_slot, k_jit, k_yaw, k_grip, k_gyaw = jax.random.split(key, 5)
        k_triplet, k_start, k_lift = jax.random.split(jax.random.fold_in(key, 1), 3)
        k_side = jax.random.fold_in(key, 2)
        if self.mixture is None:
            index = 0
        else:
            index = draw_triplet(k_triplet, self.triplet_logits, len(self.triplet_ids))
        half = self._half(index)
        radius = self._radius_all[0] if self.mixture is None else jnp.asarray(self._radius_all)[index]
        # Each object gets its own quadrant of the workspace, jittered as far as
        # its footprint allows, so objects never start overlapping.
        quadrants = jnp.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], jnp.float32) * 0.0625
        slots = quadrants[jax.random.permutation(k_slot, 4)[:3]]
        u = jax.random.uniform(k_start)  # which start: held, pregrasp, fallen, normal, above along [0, 1)
        if self.fallen > 0:  # on its side, red's footprint spans its grasp axis and its height
            fallen = (u >= self.held + self.pregrasp) & (u < self.held + self.pregrasp + self.fallen)
            radius = jnp.asarray(radius).at[0].set(jnp.where(fallen, jnp.hypot(half[0, 0], half[0, 2]), radius[0]))
        jitter = jnp.clip(0.0625 - radius - 0.003, 0.0, 0.02)[:, None]
        xy = slots + jax.random.uniform(k_jit, (3, 2), minval=-1.0, maxval=1.0) * jitter
        # Upright on the base face at a random yaw: at rest from the start, so
        # reset needs no settling simulation (which auto-reset would pay for in
        # every vmapped step, since lax.cond becomes a select).
        yaw = jax.random.uniform(k_yaw, (3,), minval=-math.pi, maxval=math.pi)
        z = jnp.asarray(half[:, 2] + 2e-4)

        grip_lo = jnp.array([-0.1, -0.1, 0.12])
        grip_hi = jnp.array([0.1, 0.1, 0.2])
        tcp = jax.random.uniform(k_grip, (3,), minval=grip_lo, maxval=grip_hi)
        gyaw = jax.random.uniform(k_gyaw, (1,), minval=-math.pi / 2, maxval=math.pi / 2)
        fingers = jnp.full((2,), scene.FINGER_MAX)
        finger_ctrl = fingers
        tcp_ctrl = tcp
        if self.pregrasp > 0 or self.held > 0 or self.above > 0:
            lifted = jax.random.uniform(k_lift, minval=0.01, maxval=0.05)
            above = u >= 1.0 - self.above  # the top of [0, 1), apart from held and pregrasp at its bottom
            over_blue = (z[2] + half[2, 2]) + half[0, 2] + 0.5 * lifted  # red's bottom 0.5-2.5 cm over blue's top
            lifted_red = u < self.held
            xy = xy.at[0].set(jnp.where(above, xy[2], xy[0]))
            z = z.at[0].set(jnp.where(above, over_blue, z[0] + jnp.where(lifted_red, lifted, 0.0)))
            held = lifted_red | above  # above is a held grasp, moved over blue
            pregrasp = (u >= self.held) & (u < self.held + self.pregrasp)
            near_red = held | pregrasp
            grasp_tcp = jnp.stack([xy[0, 0], xy[0, 1], jnp.maximum(z[0], scene.WORKSPACE_LO[2])])
            tcp = jnp.where(near_red, grasp_tcp, tcp)
            # Two-finger grasps are symmetric under pi: the wrist turns at most pi/2.
            gyaw = jnp.where(near_red, jnp.mod(yaw[0] + math.pi / 2, math.pi) - math.pi / 2, gyaw)
            hx = half[0, 0]
            finger = jnp.where(held, hx - HELD_DEPTH, jnp.where(pregrasp, hx + PREGRASP_CLEARANCE, scene.FINGER_MAX))
            fingers = jnp.stack([finger, finger])
            finger_ctrl = jnp.where(held, 0.0, fingers)  # held: commanded closed, squeezing
            sag = self._held_sag_all[0] if self.mixture is None else jnp.asarray(self._held_sag_all)[index]
            tcp_ctrl = tcp.at[2].add(jnp.where(held, sag, 0.0))  # the target above the sagged TCP
        quat = jnp.stack([jnp.cos(yaw / 2), 0 * yaw, 0 * yaw, jnp.sin(yaw / 2)], -1)
        if self.fallen > 0:  # the yaw, then a quarter turn about red's own x (grasp) axis
            side = jnp.where(jax.random.bernoulli(k_side), 1.0, -1.0) * math.sqrt(0.5)
            c, s_ = jnp.cos(yaw[0] / 2), jnp.sin(yaw[0] / 2)
            lying = jnp.stack([c * math.sqrt(0.5), c * side, s_ * side, s_ * math.sqrt(0.5)])
            quat = quat.at[0].set(jnp.where(fallen, lying, quat[0]))
            z = z.at[0].set(jnp.where(fallen, half[0, 1] + 2e-4, z[0]))
        obj_qpos = jnp.concatenate([xy, z[:, None], quat], -1).reshape(-1)  # [21]
        qpos = jnp.concatenate([tcp, gyaw, fingers, obj_qpos])

        model = self._model(index)
        data = mjx.make_data(self.mjx_model)
        data = data.replace(qpos=qpos, ctrl=jnp.concatenate([tcp_ctrl, gyaw, finger_ctrl]))
        data = mjx.kinematics(model, data)  # geom poses for cameras; no collision needed
        metrics = {k: jnp.zeros((), jnp.float32) for k in L.METRICS}
        info = {"triplet": jnp.asarray(self.triplet_ids[0] + index, jnp.int32)}
        return State(data=data, obs=self._obs(data, index), reward=jnp.zeros(()), done=jnp.zeros(()),
                     metrics=metrics, info=info)

    def step(self, state: State, action) -> State:
        data = state.data
        index = state.info["triplet"] - self.triplet_ids[0]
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

        model = self._model(index)
        data = jax.lax.fori_loop(0, self.n_substeps, lambda _, d: mjx.step(model, d), data)

        terms = self._terms(data, index)
        reward = terms["success"] if self.sparse else terms["staged"]
        metrics = {k: terms[k].astype(jnp.float32) for k in L.METRICS}
        return state.replace(data=data, obs=self._obs(data, index), reward=reward.astype(jnp.float32),
                             done=jnp.zeros(()), metrics=metrics)

    # ------------------------------------------------------------------ helpers
    def _obs(self, data, index):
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
            red - tcp, blue - red, jnp.asarray(self._half(index)).reshape(-1),
        ])
        return obs.astype(jnp.float32)

    def _touching(self, data, a: str, b: str):
        contact = data._impl.contact if hasattr(data, "_impl") else data.contact
        ga, gb = self._geom[a], self._geom[b]
        g = contact.geom
        hit = ((g[:, 0] == ga) & (g[:, 1] == gb)) | ((g[:, 0] == gb) & (g[:, 1] == ga))
        return jnp.any(hit & (contact.dist < TOUCH_DIST))

    def _terms(self, data, index):
        qpos = data.qpos
        tcp = qpos[0:3]
        red, blue = qpos[6:9], qpos[20:23]
        red_mat = _quat_to_mat(qpos[9:13])
        half = self._half(index)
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
