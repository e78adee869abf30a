"""Scripted state-based oracle for the stacking task.

`policy(obs)` is a pure, jittable function of one flat observation (layout in
envs.stack.layout) returning a 5-D action in [-1, 1]. It is stateless: the
phase is read off the physical state (finger opening, where red is), so it
recovers by itself when a grasp slips or red falls off blue:

  placed   red rests on blue's top face  -> open the fingers, then retreat upwards
  holding  red is pinched between the pads -> lift to carry height, move above
           blue, lower red onto it
  else     approach: rise to a safe height, move above red, align the finger axis
           with red's local x axis (mod pi), descend to red's centre, close

It needs no triplet-specific knowledge beyond the observation, whose last nine
entries are the objects' half extents.
"""
from __future__ import annotations

import jax.numpy as jnp

from envs.stack import layout as L
from envs.stack.scene import CONTROL_DT, MAX_SPEED, MAX_YAW_RATE, WORKSPACE_LO, YAW_LIMIT

GAIN = 0.7  # fraction of the position error commanded per control step


def _wrap_half_pi(a):
    """Angle in [-pi/2, pi/2): two-finger grasps are symmetric under pi."""
    return jnp.mod(a + jnp.pi / 2, jnp.pi) - jnp.pi / 2


def _yaw_of_x_axis(q):
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.arctan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))


def _move(err):
    return jnp.clip(GAIN * err / (MAX_SPEED * CONTROL_DT), -1.0, 1.0)


def policy(obs):
    tcp = obs[L.TCP]
    yaw = jnp.arctan2(obs[L.YAW_SIN], obs[L.YAW_COS])
    opening = obs[L.OPENING]
    red = obs[L.RED:L.RED + L.OBJECT_SIZE]
    green = obs[L.GREEN:L.GREEN + L.OBJECT_SIZE]
    blue = obs[L.BLUE:L.BLUE + L.OBJECT_SIZE]
    half = obs[L.HALF_EXTENTS].reshape(3, 3)
    red_pos, green_pos, blue_pos = red[L.POS], green[L.POS], blue[L.POS]
    red_hx, red_hz = half[0, 0], half[0, 2]
    grasp_width = 2 * red_hx
    blue_top = blue_pos[2] + half[2, 2]
    others_top = jnp.maximum(green_pos[2] + half[1, 2], blue_top)
    top_of_all = jnp.maximum(red_pos[2] + red_hz, others_top)

    rel = red_pos - tcp
    rel_xy = jnp.linalg.norm(rel[:2])
    red_blue = blue_pos[:2] - red_pos[:2]
    red_blue_xy = jnp.linalg.norm(red_blue)
    red_bottom = red_pos[2] - red_hz

    placed = (red_blue_xy < 0.02) & (jnp.abs(red_bottom - blue_top) < 0.006)
    holding = ((opening < grasp_width + 0.003) & (opening > grasp_width - 0.012)
               & (rel_xy < 0.02) & (jnp.abs(rel[2]) < 0.03))

    # Placed: open, then go straight up.
    released = opening > grasp_width + 0.015
    placed_move = jnp.where(released, jnp.array([0.0, 0.0, 1.0]), jnp.zeros(3))
    placed_action = jnp.concatenate([placed_move, jnp.array([0.0, -1.0])])

    # Holding: carry red above blue at a height that clears every object, then lower.
    carry_z = others_top + red_hz + 0.03
    lowering = red_bottom < blue_top + 0.02
    above_blue = red_blue_xy < jnp.where(lowering, 0.015, 0.006)
    lift_first = (tcp[2] < carry_z - 0.01) & ~above_blue
    place_z = tcp[2] + (blue_top + 0.002 - red_bottom)
    z_goal = jnp.where(above_blue, place_z, carry_z)
    xy_err = jnp.where(lift_first, jnp.zeros(2), red_blue)
    hold_move = _move(jnp.concatenate([xy_err, (z_goal - tcp[2])[None]]))
    hold_action = jnp.concatenate([hold_move, jnp.array([0.0, 1.0])])

    # Approach: align over red, descend, close.
    red_yaw = _yaw_of_x_axis(red[L.QUAT])
    yaw_err = _wrap_half_pi(red_yaw - yaw)
    yaw_goal = yaw + yaw_err
    yaw_err = jnp.where(yaw_goal > YAW_LIMIT, yaw_err - jnp.pi, yaw_err)
    yaw_err = jnp.where(yaw_goal < -YAW_LIMIT, yaw_err + jnp.pi, yaw_err)
    low = tcp[2] < red_pos[2] + red_hz
    aligned = (rel_xy < jnp.where(low, 0.02, 0.008)) & (jnp.abs(yaw_err) < jnp.where(low, 0.2, 0.06))
    safe_z = top_of_all + 0.045
    grasp_z = jnp.maximum(red_pos[2], WORKSPACE_LO[2])
    at_grasp = aligned & (jnp.abs(tcp[2] - grasp_z) < 0.006) & (jnp.abs(yaw_err) < 0.03)
    near_xy = rel_xy < 0.03
    rise_first = ~near_xy & (tcp[2] < safe_z - 0.01)
    z_goal = jnp.where(aligned, grasp_z, jnp.where(near_xy, jnp.maximum(tcp[2], safe_z - 0.02), safe_z))
    xy_err = jnp.where(rise_first, jnp.zeros(2), rel[:2])
    approach_move = _move(jnp.concatenate([xy_err, (z_goal - tcp[2])[None]]))
    yaw_action = jnp.clip(GAIN * yaw_err / (MAX_YAW_RATE * CONTROL_DT), -1.0, 1.0)
    approach_action = jnp.concatenate([approach_move, yaw_action[None], jnp.where(at_grasp, 1.0, -1.0)[None]])

    action = jnp.where(placed, placed_action, jnp.where(holding, hold_action, approach_action))
    return action.astype(jnp.float32)
