"""Builds the stacking scene as an MJCF string, in code (no asset files).

World frame: the table top is the plane z=0, the workspace is centred on the
origin, and "front" is the -y side, where the two cameras stand.

The robot is a gantry: slide joints x, y, z and a hinge about z carry a
parallel two-finger gripper whose body origin is the tool centre point (TCP,
midway between the finger pads, at their mid-height). So the gantry's joint
positions are the TCP position and yaw, and each finger's slide is half the
opening. The gantry bodies are gravity-compensated, so position actuators hold
them without sag and a velocity command moves the TCP by exactly
`velocity * time` once the tracking transient has passed.

Finger joints are damped (8 N s/m) but light, and damping is explicit (see
the package docstring), so each damped joint keeps timestep * damping / mass
below 1.

Contacts are listed explicitly as <pair>s (every geom has contype=conaffinity=0):
finger pads x objects, objects x objects, objects x table; 12 pairs in all.
The gantry, palm and finger links are visual only.
"""
from __future__ import annotations

import math

import numpy as np

from envs.stack.shapes import Shape, Triplet

COLOURS = {"red": "0.85 0.15 0.15 1", "green": "0.2 0.7 0.25 1", "blue": "0.15 0.3 0.85 1"}
OBJECTS = ("red", "green", "blue")

CONTROL_DT = 0.05  # s (20 Hz)
MAX_SPEED = 0.07  # m/s, TCP Cartesian velocity at |action| = 1
MAX_YAW_RATE = 1.0  # rad/s, wrist rate at |action| = 1

# Workspace of the TCP (m): 0.25 x 0.25 in xy, 0.2 high.
WORKSPACE_LO = np.array([-0.125, -0.125, 0.022])
WORKSPACE_HI = np.array([0.125, 0.125, 0.222])
YAW_LIMIT = math.pi  # rad; wrist targets are clipped to [-YAW_LIMIT, YAW_LIMIT]
FINGER_MAX = 0.0425  # m per finger, so the opening is 0..85 mm
PAD_HALF = (0.005, 0.012, 0.02)  # finger pad half sizes (x: thickness, z: height)
OBJECT_DENSITY = 600.0  # kg/m^3 (3D-printed plastic); a 5 cm cube weighs 75 g
PARK_DEPTH = 10.0  # m below its object, where the mixture scene keeps the other triplets' visible shapes


def _vec(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def _look_at(pos, target):
    """MJCF xyaxes for a camera at `pos` looking at `target` (z up)."""
    pos, target = np.asarray(pos, float), np.asarray(target, float)
    forward = target - pos
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return _vec(np.concatenate([right, up]))


def grip_geom_name(colour: str, shape: Shape) -> str:
    """The geom the finger pads touch on this object."""
    return f"{colour}_grip" if shape.kind == "mesh" and shape.grip_half_y > 0 else colour


def _object_geom(colour: str, shape: Shape) -> str:
    common = f'name="{colour}" rgba="{COLOURS[colour]}" density="{OBJECT_DENSITY}" contype="0" conaffinity="0"'
    if shape.kind == "box":
        return f'<geom {common} type="box" size="{_vec(shape.half_extents)}"/>'
    geom = f'<geom {common} type="mesh" mesh="{colour}_mesh"/>'
    if grip_geom_name(colour, shape) != colour:
        hx, _, hz = shape.half_extents
        geom += (f'<geom name="{colour}_grip" type="box" size="{_vec((hx, shape.grip_half_y, hz))}" '
                 f'density="0" contype="0" conaffinity="0" group="3" rgba="0 0 0 0"/>')
    return geom


def build_mjcf(triplet: Triplet, timestep: float, iterations: int, ls_iterations: int,
               cone: str = "pyramidal", impratio: float = 1.0,
               pad_solimp: str = "0.99 0.995 0.001 0.5 2", integrator: str = "Euler") -> str:
    """The scene of one triplet: each object is one box or mesh geom (plus red's grip box)."""
    meshes = "\n    ".join(
        f'<mesh name="{c}_mesh" vertex="{_vec(np.ravel(s.vertices))}"/>'
        for c, s in zip(OBJECTS, triplet.shapes) if s.kind == "mesh"
    )
    bodies = "\n    ".join(
        f'<body name="{c}" pos="{0.06 * (i - 1):.3f} 0 {s.half_extents[2]:.4f}">'
        f'<freejoint name="{c}"/>{_object_geom(c, s)}</body>'
        for i, (c, s) in enumerate(zip(OBJECTS, triplet.shapes))
    )
    grips = [grip_geom_name(c, s) for c, s in zip(OBJECTS, triplet.shapes)]
    return _document(meshes, bodies, grips, timestep, iterations, ls_iterations, cone, impratio, pad_solimp,
                     integrator)


def _box_corners(half) -> np.ndarray:
    return np.array([[sx * half[0], sy * half[1], sz * half[2]]
                     for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])


def build_mixture_mjcf(triplets: dict, active: int, timestep: float, iterations: int, ls_iterations: int,
                       cone: str = "pyramidal", impratio: float = 1.0,
                       pad_solimp: str = "0.99 0.995 0.001 0.5 2", integrator: str = "Euler") -> str:
    """One variant of the scene that can hold any of `triplets` ({id: Triplet}), with `active` in place.

    Every variant has the same bodies, geoms, geom types and contact pairs, so
    that the variants differ only in numbers (mesh vertices, geom frames and
    sizes, inertias) and one compiled MJX program can step any of them:
      * each object slot (red, green, blue) collides through one convex mesh
        geom named after the colour (boxes become 8-vertex meshes), invisible
        (group 3); red's pads touch the invisible box `red_grip` (the whole box
        for box-shaped reds, the inscribed grip box otherwise);
      * for the renderer, each slot also carries one visible, massless,
        non-colliding geom per triplet (`red_t1` ... `blue_t5`, exact shapes);
        those of the other triplets sit PARK_DEPTH below the object, under
        the table, where no camera sees them.
    """
    meshes, bodies = [], []
    for i, c in enumerate(OBJECTS):
        shape = triplets[active].shapes[i]
        verts = shape.vertices if shape.kind == "mesh" else _box_corners(shape.half_extents)
        meshes.append(f'<mesh name="{c}_mesh" vertex="{_vec(np.ravel(verts))}"/>')
        geoms = [f'<geom name="{c}" type="mesh" mesh="{c}_mesh" density="{OBJECT_DENSITY}" contype="0" '
                 f'conaffinity="0" group="3" rgba="0 0 0 0"/>']
        if c == "red":
            hx, hy, hz = shape.half_extents
            grip = shape.grip_half_y if shape.kind == "mesh" and shape.grip_half_y > 0 else hy
            geoms.append(f'<geom name="red_grip" type="box" size="{_vec((hx, grip, hz))}" density="0" contype="0" '
                         f'conaffinity="0" group="3" rgba="0 0 0 0"/>')
        for t, triplet in triplets.items():
            s = triplet.shapes[i]
            pos = f'pos="0 0 {0.0 if t == active else -PARK_DEPTH}"'
            common = f'name="{c}_t{t}" {pos} rgba="{COLOURS[c]}" density="0" contype="0" conaffinity="0"'
            if s.kind == "box":
                geoms.append(f'<geom {common} type="box" size="{_vec(s.half_extents)}"/>')
            else:
                meshes.append(f'<mesh name="{c}_t{t}_mesh" vertex="{_vec(np.ravel(s.vertices))}"/>')
                geoms.append(f'<geom {common} type="mesh" mesh="{c}_t{t}_mesh"/>')
        bodies.append(f'<body name="{c}" pos="{0.06 * (i - 1):.3f} 0 0.05"><freejoint name="{c}"/>{"".join(geoms)}</body>')
    return _document("\n    ".join(meshes), "\n    ".join(bodies), ["red_grip", "green", "blue"], timestep,
                     iterations, ls_iterations, cone, impratio, pad_solimp, integrator)


def _document(meshes: str, bodies: str, grips, timestep: float, iterations: int, ls_iterations: int,
              cone: str, impratio: float, pad_solimp: str, integrator: str) -> str:
    """The whole MJCF around the object assets and bodies; `grips`: the geom the pads touch on each object."""
    eulerdamp = "disable" if integrator == "Euler" else "enable"
    pad_pairs = "\n    ".join(
        f'<pair geom1="{pad}" geom2="{g}" friction="1.2 1.2 0.005 0.0001 0.0001" solimp="{pad_solimp}"/>'
        for pad in ("pad_left", "pad_right") for g in grips
    )
    obj_pairs = "\n    ".join(
        f'<pair geom1="{a}" geom2="{b}" friction="0.8 0.8 0.005 0.0001 0.0001"/>'
        for i, a in enumerate(OBJECTS) for b in OBJECTS[i + 1:]
    )
    table_pairs = "\n    ".join(
        f'<pair geom1="table" geom2="{c}" friction="0.8 0.8 0.005 0.0001 0.0001"/>' for c in OBJECTS
    )
    px, py, pz = PAD_HALF
    lo, hi = WORKSPACE_LO, WORKSPACE_HI
    cam_target = (0.0, 0.0, 0.04)
    cams = {"front_left": (-0.2, -0.45, 0.32), "front_right": (0.2, -0.45, 0.32)}
    cameras = "\n    ".join(
        f'<camera name="{n}" pos="{_vec(p)}" xyaxes="{_look_at(p, cam_target)}" fovy="45"/>' for n, p in cams.items()
    )
    return f"""
<mujoco model="stack">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep}" iterations="{iterations}" ls_iterations="{ls_iterations}"
          solver="Newton" cone="{cone}" impratio="{impratio}" integrator="{integrator}">
    <flag eulerdamp="{eulerdamp}"/>
  </option>
  <visual><global offwidth="640" offheight="480"/></visual>
  <default>
    <geom solref="0.02 1" solimp="0.95 0.99 0.001 0.5 2"/>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.5 0.45" rgb2="0.5 0.45 0.4" width="64" height="64"/>
    <material name="table" texture="grid" texrepeat="8 8" rgba="0.6 0.55 0.5 1"/>
    <material name="metal" rgba="0.4 0.4 0.45 1"/>
    {meshes}
  </asset>
  <worldbody>
    <light name="top" pos="0 -0.3 1.2" dir="0 0.25 -1" diffuse="0.9 0.9 0.9"/>
    <geom name="table" type="plane" size="0.5 0.5 0.01" material="table" contype="0" conaffinity="0"/>
    {cameras}
    <body name="gripper" pos="0 0 0" gravcomp="1">
      <joint name="x" type="slide" axis="1 0 0" range="{lo[0]} {hi[0]}" damping="45"/>
      <joint name="y" type="slide" axis="0 1 0" range="{lo[1]} {hi[1]}" damping="45"/>
      <joint name="z" type="slide" axis="0 0 1" range="{lo[2]} {hi[2]}" damping="45"/>
      <joint name="yaw" type="hinge" axis="0 0 1" damping="0.6" armature="0.01"/>
      <inertial pos="0 0 0.06" mass="0.5" diaginertia="0.002 0.002 0.001"/>
      <geom name="palm" type="box" size="0.05 0.015 0.01" pos="0 0 {pz + 0.045}" material="metal" contype="0" conaffinity="0" mass="0"/>
      <geom name="wrist" type="capsule" fromto="0 0 {pz + 0.055} 0 0 {pz + 0.12}" size="0.012" material="metal" contype="0" conaffinity="0" mass="0"/>
      <body name="finger_left" pos="{px} 0 0" gravcomp="1">
        <joint name="finger_left" type="slide" axis="1 0 0" range="0 {FINGER_MAX}" damping="8" armature="0.05"/>
        <inertial pos="0 0 0.02" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
        <geom name="pad_left" type="box" size="{px} {py} {pz}" rgba="0.15 0.15 0.15 1" contype="0" conaffinity="0" mass="0"/>
        <geom name="link_left" type="box" size="{px} {py * 0.8} 0.02" pos="{px * 0.5} 0 {pz + 0.02}" material="metal" contype="0" conaffinity="0" mass="0"/>
      </body>
      <body name="finger_right" pos="{-px} 0 0" gravcomp="1">
        <joint name="finger_right" type="slide" axis="-1 0 0" range="0 {FINGER_MAX}" damping="8" armature="0.05"/>
        <inertial pos="0 0 0.02" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
        <geom name="pad_right" type="box" size="{px} {py} {pz}" rgba="0.15 0.15 0.15 1" contype="0" conaffinity="0" mass="0"/>
        <geom name="link_right" type="box" size="{px} {py * 0.8} 0.02" pos="{-px * 0.5} 0 {pz + 0.02}" material="metal" contype="0" conaffinity="0" mass="0"/>
      </body>
    </body>
    {bodies}
  </worldbody>
  <contact>
    {pad_pairs}
    {obj_pairs}
    {table_pairs}
  </contact>
  <actuator>
    <position name="x" joint="x" kp="1000" ctrlrange="{lo[0]} {hi[0]}"/>
    <position name="y" joint="y" kp="1000" ctrlrange="{lo[1]} {hi[1]}"/>
    <position name="z" joint="z" kp="1000" ctrlrange="{lo[2]} {hi[2]}"/>
    <position name="yaw" joint="yaw" kp="10" ctrlrange="{-YAW_LIMIT} {YAW_LIMIT}"/>
    <position name="finger_left" joint="finger_left" kp="300" forcerange="-15 15" ctrlrange="0 {FINGER_MAX}"/>
    <position name="finger_right" joint="finger_right" kp="300" forcerange="-15 15" ctrlrange="0 {FINGER_MAX}"/>
  </actuator>
</mujoco>
"""
