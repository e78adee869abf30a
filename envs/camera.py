"""Pure-JAX ray-cast cameras over MJX geoms: uint8 pixels inside `jit` and `vmap`.

One ray per pixel from an MJCF camera (`data.cam_xpos`, `data.cam_xmat`, the
model's `cam_fovy`) is intersected analytically with every visible geom. The
geoms are grouped by type on the host when the `Renderer` is built, so the
traced program holds one vectorised intersection per geom type present in the
model (a scene of boxes and meshes never evaluates the capsule code). The
visible geoms are few and known at trace time, so the cast visits them one by
one, keeping per ray the nearest distance, geom id, analytic normal and
colour so far. Every operation is element-wise over the rays (poses and sizes
are per-env scalars), so XLA fuses the whole cast and the shading into one
loop that reads each ray's direction once and writes one packed RGB word per
pixel: no [geoms, rays] intermediate and no per-ray gather.

Conventions (matching native MuJoCo's `mj_ray` and default visualisation):
  * visible geoms: groups 0, 1, 2 (mjvOption's default), colour alpha > 0;
    planes are one-sided (seen from +z only) and clipped to their size when
    the size is > 0; meshes are rendered as their convex hull.
  * colour: the material's rgba unless the geom sets its own rgba; a plane's
    2-D material texture is sampled (nearest texel), other textures are not.
  * depth is the distance along the ray in metres (`inf` where nothing is
    hit); segmentation is the geom id (-1 where nothing is hit).
  * the camera is assumed to be outside every visible geom; its field of
    view is `cam_fovy` (sensor-size / intrinsics cameras are not modelled).
  * geom sizes, colours and mesh hulls are constants of the MjModel given to
    `Renderer`; per-env randomised sizes or colours in an mjx.Model are not seen.
Lighting is Lambert: ambient + a headlight along the view direction + one
directional light; no shadows, no specular highlights, no reflections.
"""
from __future__ import annotations

import dataclasses
import warnings
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

PLANE = int(mujoco.mjtGeom.mjGEOM_PLANE)
SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
ELLIPSOID = int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)
CYLINDER = int(mujoco.mjtGeom.mjGEOM_CYLINDER)
BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
MESH = int(mujoco.mjtGeom.mjGEOM_MESH)

DEFAULT_GEOMGROUP = (1, 1, 1, 0, 0, 0)  # mjvOption default: groups 3-5 hidden
_EPS = 1e-9
_INF = jnp.inf


class Frame(NamedTuple):
    """One rendered image. Unused fields cost nothing under `jit` (dead code)."""

    rgb: jax.Array  # uint8 [H, W, 3]
    depth: jax.Array  # float32 [H, W], distance along the ray, inf where nothing is hit
    segmentation: jax.Array  # int32 [H, W], geom id, -1 where nothing is hit


@dataclasses.dataclass(frozen=True)
class Lighting:
    ambient: float = 0.3
    headlight: float = 0.35  # diffuse light along the camera's view direction
    diffuse: float = 0.45  # directional light along `direction`
    direction: tuple = (-0.3, 0.4, -1.0)  # world frame, pointing from the light
    sky_top: tuple = (0.45, 0.6, 0.8)  # background colour seen looking straight up
    sky_bottom: tuple = (0.1, 0.12, 0.16)  # ... and straight down


# ----------------------------------------------------------------------------
# Ray-geom intersections in the geom's local frame.
# Arguments are tuples of components: size (sx, sy, sz) and origin (px, py,
# pz) are per-env scalars, the directions (dx, dy, dz) are [R]; result t [R].
# Only the near root is used: the camera is outside the geom.
# ----------------------------------------------------------------------------


def _near_root(a, b, c):
    """Smallest t >= 0 of a t^2 + 2 b t + c = 0 (inf if none)."""
    disc = b * b - a * c
    t = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / jnp.maximum(a, _EPS)
    return jnp.where((disc >= 0.0) & (t >= 0.0), t, _INF)


def _hit_plane(s, p, d, _):
    t = -p[2] / jnp.where(d[2] < -_EPS, d[2], -1.0)
    x, y = p[0] + t * d[0], p[1] + t * d[1]
    inside = ((s[0] <= 0) | (jnp.abs(x) <= s[0])) & ((s[1] <= 0) | (jnp.abs(y) <= s[1]))
    return jnp.where((d[2] < -_EPS) & (t >= 0.0) & inside, t, _INF)


def _hit_sphere(s, p, d, _):
    a = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    b = p[0] * d[0] + p[1] * d[1] + p[2] * d[2]
    c = p[0] * p[0] + p[1] * p[1] + p[2] * p[2] - s[0] * s[0]
    return _near_root(a, b, c)


def _hit_ellipsoid(s, p, d, _):
    q = [p[i] / s[i] for i in range(3)]
    e = [d[i] / s[i] for i in range(3)]
    a = e[0] * e[0] + e[1] * e[1] + e[2] * e[2]
    b = q[0] * e[0] + q[1] * e[1] + q[2] * e[2]
    c = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] - 1.0
    return _near_root(a, b, c)


def _hit_side(s, p, d):
    """Round side of a z-axis cylinder of radius s[0], half-height s[1]."""
    a = d[0] * d[0] + d[1] * d[1]
    b = p[0] * d[0] + p[1] * d[1]
    c = p[0] * p[0] + p[1] * p[1] - s[0] * s[0]
    t = _near_root(a, b, c)
    return jnp.where(jnp.abs(p[2] + t * d[2]) <= s[1], t, _INF)


def _hit_capsule(s, p, d, _):
    t = _hit_side(s, p, d)
    a = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    for sign in (1.0, -1.0):
        qz = p[2] - sign * s[1]
        b = p[0] * d[0] + p[1] * d[1] + qz * d[2]
        c = p[0] * p[0] + p[1] * p[1] + qz * qz - s[0] * s[0]
        tc = _near_root(a, b, c)
        on_cap = sign * (p[2] + tc * d[2]) >= s[1]
        t = jnp.minimum(t, jnp.where(on_cap, tc, _INF))
    return t


def _hit_cylinder(s, p, d, _):
    t = _hit_side(s, p, d)
    for sign in (1.0, -1.0):
        tc = (sign * s[1] - p[2]) / jnp.where(jnp.abs(d[2]) > _EPS, d[2], _EPS)
        x, y = p[0] + tc * d[0], p[1] + tc * d[1]
        ok = (tc >= 0.0) & (x * x + y * y <= s[0] * s[0]) & (jnp.abs(d[2]) > _EPS)
        t = jnp.minimum(t, jnp.where(ok, tc, _INF))
    return t


def _hit_box(s, p, d, _):
    t_near, t_far = -_INF, _INF
    for i in range(3):
        inv = 1.0 / jnp.where(jnp.abs(d[i]) > _EPS, d[i], _EPS)
        t1, t2 = (-s[i] - p[i]) * inv, (s[i] - p[i]) * inv
        t_near = jnp.maximum(t_near, jnp.minimum(t1, t2))
        t_far = jnp.minimum(t_far, jnp.maximum(t1, t2))
    return jnp.where((t_near <= t_far) & (t_near >= 0.0), t_near, _INF)


def _hit_mesh_world(o, D, pos, mat, planes):
    """Convex hull as the intersection of half-spaces n.x <= c (`planes` [F, 4], local frame).

    The face planes are moved to the world frame (per-env scalars), so each
    face costs one dot product per ray.
    """
    t_near, t_far, blocked = -_INF, _INF, False
    for f in range(planes.shape[0]):
        nw = [mat[i, 0] * planes[f, 0] + mat[i, 1] * planes[f, 1] + mat[i, 2] * planes[f, 2] for i in range(3)]
        num = planes[f, 3] + sum(nw[i] * (pos[i] - o[i]) for i in range(3))
        den = nw[0] * D[0] + nw[1] * D[1] + nw[2] * D[2]
        t = num / jnp.where(jnp.abs(den) > _EPS, den, 1.0)
        t_near = jnp.where(den < -_EPS, jnp.maximum(t_near, t), t_near)
        t_far = jnp.where(den > _EPS, jnp.minimum(t_far, t), t_far)
        blocked = blocked | ((jnp.abs(den) <= _EPS) & (num < 0.0))
    return jnp.where((t_near <= t_far) & (t_near >= 0.0) & ~blocked, t_near, _INF)


def _hit_geom(gtype, o, D, pos, mat, size, planes):
    """Distance [R] along world rays (origin o, directions D, components) to one geom."""
    if gtype == MESH:
        return _hit_mesh_world(o, D, pos, mat, planes)
    rel = tuple(o[i] - pos[i] for i in range(3))
    if gtype == SPHERE:  # rotation-invariant
        return _hit_sphere(size, rel, D, None)
    p = tuple(mat[0, i] * rel[0] + mat[1, i] * rel[1] + mat[2, i] * rel[2] for i in range(3))
    d = tuple(mat[0, i] * D[0] + mat[1, i] * D[1] + mat[2, i] * D[2] for i in range(3))
    return _HIT[gtype](size, p, d, None)


# ----------------------------------------------------------------------------
# Analytic normals at local hit points x = (x0, x1, x2) [R] on a geom of size
# s = (s0, s1, s2); local components, element-wise like the intersections.
# ----------------------------------------------------------------------------


def _unit(v):
    inv = 1.0 / jnp.maximum(jnp.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]), _EPS)
    return tuple(c * inv for c in v)


def _normal_plane(s, x, _):
    return jnp.zeros_like(x[0]), jnp.zeros_like(x[0]), jnp.ones_like(x[0])


def _normal_sphere(s, x, _):
    return _unit(x)


def _normal_ellipsoid(s, x, _):
    return _unit(tuple(x[i] / (s[i] * s[i]) for i in range(3)))


def _normal_capsule(s, x, _):
    return _unit((x[0], x[1], x[2] - jnp.clip(x[2], -s[1], s[1])))


def _normal_cylinder(s, x, _):
    rho = jnp.sqrt(x[0] * x[0] + x[1] * x[1])
    on_cap = (s[1] - jnp.abs(x[2])) * s[0] < (s[0] - rho) * s[1]
    side = _unit((x[0], x[1], jnp.zeros_like(x[0])))
    cap = (0.0, 0.0, jnp.sign(x[2]))
    return tuple(jnp.where(on_cap, c, sd) for c, sd in zip(cap, side))


def _normal_box(s, x, _):
    # The face whose slab the point is closest to leaving: the largest |x_i| / s_i.
    a = [jnp.abs(x[i]) / s[i] for i in range(3)]
    ax0 = (a[0] >= a[1]) & (a[0] >= a[2])
    ax1 = ~ax0 & (a[1] >= a[2])
    ax2 = ~ax0 & ~ax1
    return tuple(jnp.where(on, jnp.sign(x[i]), 0.0) for i, on in enumerate((ax0, ax1, ax2)))


def _normal_mesh(s, x, planes):
    """`planes`: the hull's faces, a list of F tuples (n0, n1, n2, c)."""
    # The face the ray entered through is the one the hit point lies on: the largest n.x - c.
    best = -_INF
    n = (0.0, 0.0, 0.0)
    for f in planes:
        excess = f[0] * x[0] + f[1] * x[1] + f[2] * x[2] - f[3]
        more = excess > best
        best = jnp.where(more, excess, best)
        n = tuple(jnp.where(more, f[i], n[i]) for i in range(3))
    return n


_HIT = {PLANE: _hit_plane, SPHERE: _hit_sphere, CAPSULE: _hit_capsule, ELLIPSOID: _hit_ellipsoid,
        CYLINDER: _hit_cylinder, BOX: _hit_box}  # meshes: _hit_mesh_world, in the world frame
_NORMAL = {PLANE: _normal_plane, SPHERE: _normal_sphere, CAPSULE: _normal_capsule, ELLIPSOID: _normal_ellipsoid,
           CYLINDER: _normal_cylinder, BOX: _normal_box, MESH: _normal_mesh}
SUPPORTED_TYPES = tuple(_NORMAL)


# ----------------------------------------------------------------------------
# Host-side scene description, built once from the MjModel.
# ----------------------------------------------------------------------------


def _hull_planes(vert: np.ndarray) -> np.ndarray:
    """Unique face planes (n, c) with n.x <= c inside, of the convex hull of `vert`."""
    from scipy.spatial import ConvexHull

    eq = ConvexHull(vert).equations  # n.x + offset <= 0 inside, |n| = 1
    planes = np.concatenate([eq[:, :3], -eq[:, 3:]], axis=1)
    _, keep = np.unique(np.round(planes, 6), axis=0, return_index=True)
    return planes[np.sort(keep)]


def _colours(m: mujoco.MjModel) -> np.ndarray:
    """Rendered rgba per geom: material rgba unless the geom sets its own (MuJoCo's rule)."""
    rgba = m.geom_rgba.astype(np.float64).copy()
    default = np.all(np.isclose(rgba, [0.5, 0.5, 0.5, 1.0]), axis=1)
    use_mat = (m.geom_matid >= 0) & default
    rgba[use_mat] = m.mat_rgba[m.geom_matid[use_mat]]
    return rgba


def _plane_textures(m: mujoco.MjModel, ids: np.ndarray):
    """Per-plane nearest-texel lookup tables: flat texels and (adr, w, h, sx, sy) per plane."""
    texels, meta, offset = [np.zeros((1, 3), np.float32)], [], 1
    rgb_role = int(mujoco.mjtTextureRole.mjTEXROLE_RGB)
    for g in ids:
        mat = m.geom_matid[g]
        tex = -1
        if mat >= 0:
            texid = m.mat_texid[mat]
            tex = int(texid[rgb_role] if np.ndim(texid) else texid)
        if tex < 0 or m.tex_type[tex] != int(mujoco.mjtTexture.mjTEXTURE_2D) or m.tex_nchannel[tex] < 3:
            meta.append((0, 1, 1, 0.0, 0.0))
            continue
        w, h, ch = int(m.tex_width[tex]), int(m.tex_height[tex]), int(m.tex_nchannel[tex])
        data = m.tex_data[m.tex_adr[tex]: m.tex_adr[tex] + w * h * ch].reshape(h * w, ch)[:, :3]
        texels.append(data.astype(np.float32) / 255.0)
        rep = m.mat_texrepeat[mat]
        if m.mat_texuniform[mat]:  # texrepeat counts repeats per metre
            sx, sy = rep[0], rep[1]
        else:  # texrepeat counts repeats across the plane
            size = np.where(m.geom_size[g][:2] > 0, m.geom_size[g][:2], 1.0)
            sx, sy = rep[0] / (2 * size[0]), rep[1] / (2 * size[1])
        meta.append((offset, w, h, float(sx), float(sy)))
        offset += w * h
    return np.concatenate(texels), meta


@dataclasses.dataclass(frozen=True)
class _Group:
    """The visible geoms of one type: static ids and constants."""

    type: int
    ids: np.ndarray  # int32 [G]
    size: np.ndarray  # float32 [G, 3]
    rgb: np.ndarray  # float32 [G, 3]
    planes: np.ndarray | None = None  # float32 [G, F, 4] (meshes), padded with 0.x <= 1
    faces: tuple = ()  # per geom: its number of hull faces (meshes)
    tex_meta: np.ndarray | None = None  # float32 [G, 5] (planes): adr, w, h, scale x, scale y


class Renderer:
    """Renders MJCF cameras of one model from `mjx.Data`; every method is jittable and vmappable.

    Geometry constants (sizes, colours, hull planes, textures) are read once from
    `mj_model`; poses are read from the data (`geom_xpos`, `geom_xmat`,
    `cam_xpos`, `cam_xmat`), so the data must have been through `mjx.forward`
    (every `mjx.step` is).
    """

    def __init__(self, mj_model: mujoco.MjModel, geomgroup: Sequence[int] = DEFAULT_GEOMGROUP,
                 lighting: Lighting = Lighting()):
        m = mj_model
        self.mj_model = m
        self.lighting = lighting
        self.fovy = np.asarray(m.cam_fovy, np.float64)  # degrees [ncam]
        rgba = _colours(m)
        group_on = np.asarray(geomgroup, bool)[np.clip(m.geom_group, 0, 5)]
        # mj_ray's rule: a geom with a material is hidden by its material's alpha, else by its own.
        mat_rgba = np.concatenate([m.mat_rgba, np.ones((1, 4))])  # index -1: no material
        mat_alpha = np.where(m.geom_matid >= 0, mat_rgba[m.geom_matid, 3], m.geom_rgba[:, 3])
        visible = group_on & (mat_alpha > 0) & (rgba[:, 3] > 0)
        unsupported = visible & ~np.isin(m.geom_type, SUPPORTED_TYPES)
        if unsupported.any():
            warnings.warn(f"camera: geoms {np.flatnonzero(unsupported).tolist()} have unsupported types "
                          f"{sorted(set(m.geom_type[unsupported].tolist()))} and are not rendered")
        self.groups = []
        self._texels = None
        for gtype in SUPPORTED_TYPES:
            ids = np.flatnonzero(visible & (m.geom_type == gtype)).astype(np.int32)
            if ids.size == 0:
                continue
            extra = {}
            if gtype == MESH:
                hulls = []
                for g in ids:
                    mesh = m.geom_dataid[g]
                    adr, num = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
                    hulls.append(_hull_planes(m.mesh_vert[adr: adr + num].astype(np.float64)))
                faces = max(len(h) for h in hulls)
                # Padding planes 0.x <= 1 hold everywhere and never bound a ray.
                planes = np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (len(ids), faces, 1))
                for i, h in enumerate(hulls):
                    planes[i, : len(h)] = h
                extra["planes"] = planes.astype(np.float32)
                extra["faces"] = tuple(len(h) for h in hulls)
            if gtype == PLANE:
                texels, meta = _plane_textures(m, ids)
                self._texels = jnp.asarray(texels)
                extra["tex_meta"] = np.asarray(meta, np.float32)
            self.groups.append(_Group(gtype, ids, m.geom_size[ids].astype(np.float32),
                                      rgba[ids, :3].astype(np.float32), **extra))

    # -- cameras -------------------------------------------------------------

    def camera_id(self, camera: int | str) -> int:
        if isinstance(camera, str):
            cam = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
            if cam < 0:
                names = [self.mj_model.camera(i).name for i in range(self.mj_model.ncam)]
                raise ValueError(f"unknown camera {camera!r}; valid cameras: {', '.join(names) or '(none)'}")
            return cam
        if not 0 <= camera < self.mj_model.ncam:
            raise ValueError(f"camera id {camera} out of range; the model has {self.mj_model.ncam} cameras")
        return int(camera)

    def _camera_rays(self, data, cam: int, height: int, width: int, aspect: float | None):
        """Camera position [3] and unit world ray directions, 3 components of [H*W]."""
        aspect = width / height if aspect is None else aspect
        half = np.tan(np.deg2rad(self.fovy[cam]) / 2)
        v = (1.0 - 2.0 * (np.arange(height) + 0.5) / height) * half
        u = (2.0 * (np.arange(width) + 0.5) / width - 1.0) * half * aspect
        local = np.stack([np.broadcast_to(u[None, :], (height, width)), np.broadcast_to(v[:, None], (height, width)),
                          -np.ones((height, width))], -1).reshape(-1, 3)  # camera looks along its -z, y up
        local = (local / np.linalg.norm(local, axis=-1, keepdims=True)).astype(np.float32)
        xmat = data.cam_xmat[cam].astype(jnp.float32)
        # World directions element-wise (constants times the camera's rotation): fuses into the cast.
        D = tuple(xmat[i, 0] * local[:, 0] + xmat[i, 1] * local[:, 1] + xmat[i, 2] * local[:, 2] for i in range(3))
        return data.cam_xpos[cam].astype(jnp.float32), D

    def rays(self, data, camera: int | str, height: int, width: int, aspect: float | None = None):
        """Ray origin [3] and unit directions [H, W, 3] (world frame) through pixel centres.

        `aspect` is the image plane's width / height (default width / height);
        giving it separately renders a camera's field of view at an anisotropic
        resolution, e.g. a square camera at half width.
        """
        cam = self.camera_id(camera)
        origin, D = self._camera_rays(data, cam, height, width, aspect)
        return origin, jnp.stack(D, -1).reshape(height, width, 3)

    # -- ray casting -----------------------------------------------------------

    def cast(self, data, origin, dirs):
        """Nearest hit of rays from one origin [3] along unit dirs [R, 3].

        Returns depth [R] (inf: no hit), geom id [R] (-1), world normal [R, 3]
        (facing the ray) and base colour [R, 3] in [0, 1].
        """
        t, gid, normal, rgb = self._cast(data, origin, tuple(dirs[:, i] for i in range(3)))
        return t, gid, jnp.stack(normal, -1), jnp.stack(rgb, -1)

    def _cast(self, data, origin, D):
        """`cast` on direction components D = (Dx, Dy, Dz) [R]; normal and colour as components.

        The geoms are visited one by one, keeping per ray the nearest hit so far and
        that geom's id, world normal and colour (the normal is evaluated for every
        geom and kept only where it is the nearest: cheaper than gathering the
        winner's pose afterwards, and it keeps the whole cast one element-wise loop).
        """
        o = tuple(origin[i] for i in range(3))
        best_t = jnp.full(D[0].shape, _INF, jnp.float32)
        best_id = jnp.full(D[0].shape, -1, jnp.int32)
        normal = (0.0, 0.0, 0.0)
        rgb = (0.0, 0.0, 0.0)
        xpos = data.geom_xpos.astype(jnp.float32)
        xmat = data.geom_xmat.astype(jnp.float32)
        for grp in self.groups:
            for k, g in enumerate(grp.ids):
                planes = None if grp.planes is None else grp.planes[k, : grp.faces[k]]
                size = tuple(float(s) for s in grp.size[k])
                pos, mat = xpos[g], xmat[g]
                t = _hit_geom(grp.type, o, D, pos, mat, size, planes)
                tt = jnp.where(jnp.isfinite(t), t, 0.0)
                rel = [o[i] + tt * D[i] - pos[i] for i in range(3)]
                x = tuple(mat[0, i] * rel[0] + mat[1, i] * rel[1] + mat[2, i] * rel[2] for i in range(3))
                faces = None if planes is None else [tuple(float(v) for v in f) for f in planes]
                n = _NORMAL[grp.type](size, x, faces)
                n = [mat[i, 0] * n[0] + mat[i, 1] * n[1] + mat[i, 2] * n[2] for i in range(3)]
                colour = [float(c) for c in grp.rgb[k]]
                if grp.tex_meta is not None and grp.tex_meta[k, 0] > 0:
                    texel = self._plane_texel([float(v) for v in grp.tex_meta[k]], x)
                    colour = [colour[i] * texel[i] for i in range(3)]
                closer = t < best_t
                best_t = jnp.where(closer, t, best_t)
                best_id = jnp.where(closer, jnp.int32(g), best_id)
                normal = tuple(jnp.where(closer, n[i], normal[i]) for i in range(3))
                rgb = tuple(jnp.where(closer, colour[i], rgb[i]) for i in range(3))
        facing = normal[0] * D[0] + normal[1] * D[1] + normal[2] * D[2] > 0
        normal = [jnp.where(facing, -c, c) for c in normal]
        return best_t, best_id, tuple(normal), tuple(rgb)

    def _plane_texel(self, meta, x):
        """Nearest texel (r, g, b) of a textured plane (`meta`: adr, w, h, scale x, scale y) at local hit points x."""
        adr, w, h, sx, sy = meta
        col = jnp.floor(jnp.mod(x[0] * sx, 1.0) * w)
        row = jnp.floor(jnp.mod(x[1] * sy, 1.0) * h)
        idx = adr + jnp.clip(row, 0, h - 1) * w + jnp.clip(col, 0, w - 1)
        texel = self._texels[idx.astype(jnp.int32)]
        return [texel[:, i] for i in range(3)]

    def shade(self, dirs, t, normal, rgb):
        """Lambert-shaded uint8 colours [R, 3] from `cast`'s outputs; background where t is inf."""
        split = lambda x: tuple(x[:, i] for i in range(3))  # noqa: E731
        return self._shade(split(dirs), t, split(normal), split(rgb))

    def _shade(self, D, t, normal, rgb):
        """`shade` on components."""
        lt = self.lighting
        light = np.asarray(lt.direction, np.float64)
        light = light / np.linalg.norm(light)
        view = -(normal[0] * D[0] + normal[1] * D[1] + normal[2] * D[2])
        sun = -(normal[0] * light[0] + normal[1] * light[1] + normal[2] * light[2])
        lambert = lt.ambient + lt.headlight * jnp.maximum(view, 0.0) + lt.diffuse * jnp.maximum(sun, 0.0)
        up = 0.5 * (D[2] + 1.0)
        hit = jnp.isfinite(t)
        packed = jnp.zeros(t.shape, jnp.uint32)
        for i in range(3):
            sky = up * lt.sky_top[i] + (1.0 - up) * lt.sky_bottom[i]
            colour = jnp.where(hit, rgb[i] * lambert, sky)
            packed = packed | (jnp.round(jnp.clip(colour, 0.0, 1.0) * 255.0).astype(jnp.uint32) << (8 * i))
        # One packed word per ray: XLA evaluates the (fused) cast once per ray rather than once
        # per channel; the bytes are little-endian (r, g, b, 0).
        return jax.lax.bitcast_convert_type(packed, jnp.uint8)[..., :3]

    def render(self, data, camera: int | str, height: int, width: int, aspect: float | None = None) -> Frame:
        """Renders one camera of one (un-batched) `mjx.Data`; `jax.vmap` it over envs."""
        cam = self.camera_id(camera)
        origin, D = self._camera_rays(data, cam, height, width, aspect)
        t, geom, normal, rgb = self._cast(data, origin, D)
        pixels = self._shade(D, t, normal, rgb)
        return Frame(rgb=pixels.reshape(height, width, 3), depth=t.reshape(height, width),
                     segmentation=geom.reshape(height, width))
