"""Parametric object shapes and the five named triplets.

Every shape is a convex solid with a flat base face, described in its body
frame: the origin is the centre of its axis-aligned bounding box, so an
upright object at rest has its body at height `half_extents[2]`. Shapes are
either exact boxes (MJX's box collider) or convex meshes with 2n vertices
(n-gon prisms), well inside MJX's guidance for mesh-mesh collisions.

Two-finger grasp convention: every red object has a pair of parallel faces
normal to its local x axis, so the oracle (and a learner) can grasp it by
aligning the fingers' closing axis with the object's local x axis (mod pi).
The finger pads touch a mesh-shaped red object through an invisible box
inscribed between those two faces (`grip_half_y`): MJX's box-box collider
gives steady grasps, while its box-mesh collider lets a squeezed mesh jitter
between the pads (contacts flicker, pads sink in by millimetres).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np


@dataclasses.dataclass(frozen=True)
class Shape:
    name: str
    kind: str  # "box" or "mesh"
    half_extents: tuple  # half sizes of the bounding box in the body frame (m)
    vertices: tuple = ()  # mesh only: ((x, y, z), ...) in the body frame
    grip_half_y: float = 0.0  # mesh only: half width (y) of the box inscribed between the x faces

    @property
    def radius(self) -> float:
        """Radius of the smallest base-centred circle that covers the footprint."""
        if self.kind == "box":
            return math.hypot(self.half_extents[0], self.half_extents[1])
        v = np.asarray(self.vertices)
        return float(np.max(np.hypot(v[:, 0], v[:, 1])))


def box(name: str, sx: float, sy: float, sz: float) -> Shape:
    """A box of full sizes sx, sy, sz (a cube when all are equal)."""
    return Shape(name, "box", (sx / 2, sy / 2, sz / 2))


def _centred(name: str, verts: np.ndarray, grip_half_y: float = 0.0) -> Shape:
    lo, hi = verts.min(0), verts.max(0)
    centre = (lo + hi) / 2
    verts = verts - centre
    half = (hi - lo) / 2
    return Shape(name, "mesh", tuple(float(h) for h in half), tuple(tuple(float(c) for c in v) for v in verts),
                 float(grip_half_y))


def prism(name: str, sides: int, across: float, height: float, phase: float = 0.0) -> Shape:
    """A regular `sides`-gon prism standing on a polygon face.

    `across` is the circumscribed diameter. Vertices sit at angles
    phase + pi/n + 2 pi k/n, so with phase 0 one face is normal to +x and an
    even polygon also has the opposite face normal to -x (graspable along x);
    odd polygons are meant as bases and distractors.
    """
    if not 3 <= sides <= 8:
        raise ValueError(f"sides={sides} must be in 3..8")
    r = across / 2
    angles = phase + math.pi / sides + 2 * math.pi * np.arange(sides) / sides
    ring = np.stack([r * np.cos(angles), r * np.sin(angles)], -1)
    bottom = np.concatenate([ring, np.zeros((sides, 1))], -1)
    top = np.concatenate([ring, np.full((sides, 1), height)], -1)
    # Between the two x faces of an even polygon lies a box as wide as one side.
    grip = r * math.sin(math.pi / sides) if sides % 2 == 0 else 0.0
    return _centred(name, np.concatenate([bottom, top]), grip)


def extruded(name: str, profile_yz, length: float, grip_half_y: float) -> Shape:
    """A prism whose cross-section `profile_yz` (convex polygon in the y-z plane,
    base edge on z=0) is extruded along x: the two end faces are normal to x."""
    p = np.asarray(profile_yz, dtype=np.float64)
    n = len(p)
    left = np.concatenate([np.full((n, 1), -length / 2), p], -1)
    right = np.concatenate([np.full((n, 1), length / 2), p], -1)
    return _centred(name, np.concatenate([left, right]), grip_half_y)


def trapezoid(name: str, bottom: float, top: float, height: float, length: float) -> Shape:
    """Isosceles trapezoid cross-section (in y-z), extruded along x."""
    return extruded(name, [(-bottom / 2, 0), (bottom / 2, 0), (top / 2, height), (-top / 2, height)], length, top / 2)


def parallelogram(name: str, width: float, height: float, shear: float, length: float) -> Shape:
    """Parallelogram cross-section (in y-z) sheared by `shear` metres over its
    height, extruded along x: the top face is offset from the base."""
    return extruded(name, [(-width / 2, 0), (width / 2, 0), (width / 2 + shear, height), (-width / 2 + shear, height)], length,
                    (width - shear) / 2)


@dataclasses.dataclass(frozen=True)
class Triplet:
    red: Shape  # to be stacked on blue
    green: Shape  # distractor
    blue: Shape  # base
    note: str

    @property
    def shapes(self):
        return (self.red, self.green, self.blue)


TRIPLETS = {
    1: Triplet(
        red=box("cube_5", 0.05, 0.05, 0.05),
        green=box("cube_5", 0.05, 0.05, 0.05),
        blue=box("slab_8x8x4", 0.08, 0.08, 0.04),
        note="red 5 cm cube on a wide 8x8x4 cm slab; green 5 cm cube. Easiest.",
    ),
    2: Triplet(
        red=prism("hexagon_5", 6, 0.056, 0.045),
        green=prism("triangle_7", 3, 0.07, 0.04),
        blue=prism("octagon_8", 8, 0.085, 0.035),
        note="red hexagonal prism (4.9 cm across flats) on a wide octagonal prism; green triangular prism.",
    ),
    3: Triplet(
        red=trapezoid("trapezoid_5", bottom=0.06, top=0.035, height=0.045, length=0.045),
        green=prism("pentagon_6", 5, 0.06, 0.04),
        blue=box("box_7x7x3", 0.07, 0.07, 0.03),
        note="red trapezoid prism (grasped across its 4.5 cm length) on a 7x7x3 cm box; green pentagonal prism.",
    ),
    4: Triplet(
        red=parallelogram("parallelogram_5", width=0.035, height=0.05, shear=0.015, length=0.045),
        green=box("box_4x7x3", 0.04, 0.07, 0.03),
        blue=prism("pentagon_7", 5, 0.07, 0.035),
        note="red sheared parallelogram prism (off-centre top) on a pentagonal prism; green flat box.",
    ),
    5: Triplet(
        red=box("pillar_3x3x8", 0.03, 0.03, 0.08),
        green=prism("octagon_6", 8, 0.06, 0.05),
        blue=trapezoid("trapezoid_7", bottom=0.075, top=0.045, height=0.04, length=0.06),
        note="tall 3x3x8 cm pillar (tips over easily) on a trapezoid prism with a narrow 4.5x6 cm top; green octagon.",
    ),
}
