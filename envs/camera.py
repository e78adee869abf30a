"""Pure-JAX ray-cast cameras over MJX geoms: uint8 pixels inside `jit` and `vmap`.

One ray per pixel from an MJCF camera (`data.cam_xpos`, `data.cam_xmat`, the
model's `cam_fovy`) is intersected analytically with every visible geom. The
geoms are grouped by type on the host when the `Renderer` is built, so the
traced program holds one vectorised intersection per geom type present in the
model (a scene of boxes and meshes never evaluates the capsule code). Each
intersection is written element-wise over [geoms, rays] so that XLA fuses it
into the min-reduction over geoms instead of materialising [geoms, rays, ...].
Only then is each ray's nearest geom gathered (pose, size, colour) and its
analytic normal evaluated: one gather per ray, whatever the number of types.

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
# Arguments are tuples of components: size (sx, sy, sz) [G, 1], origin
# (px, py, pz) [G, 1] and direction (dx, dy, dz) [G, R]; result t [G, R].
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


def _hit_mesh(s, p, d, planes):
    """Convex hull as an intersection of half-spaces n.x <= c, planes [G, 1, F, 4]."""
    n = [planes[..., i] for i in range(3)]
    c = planes[..., 3]
    num = c - (n[0] * p[0][..., None] + n[1] * p[1][..., None] + n[2] * p[2][..., None])  # [G, 1, F]
    den = n[0] * d[0][..., None] + n[1] * d[1][..., None] + n[2] * d[2][..., None]  # [G, R, F]
    t = num / jnp.where(jnp.abs(den) > _EPS, den, 1.0)
    t_near = jnp.max(jnp.where(den < -_EPS, t, -_INF), axis=-1)
    t_far = jnp.min(jnp.where(den > _EPS, t, _INF), axis=-1)
    outside_parallel = jnp.any((jnp.abs(den) <= _EPS) & (num < 0.0), axis=-1)
    return jnp.where((t_near <= t_far) & (t_near >= 0.0) & ~outside_parallel, t_near, _INF)


# ----------------------------------------------------------------------------
# Analytic normals at a hit point x (local frame) of the winning geom, [R, 3].
# ----------------------------------------------------------------------------


def _rmatvec(mat, v):
    """mat.T @ v over leading axes, element-wise (for the few per-geom vectors)."""
    return jnp.sum(mat * v[..., :, None], axis=-2)


def _normalize(v):
    return v / jnp.maximum(jnp.linalg.norm(v, axis=-1, keepdims=True), _EPS)


def _normal_plane(s, x, _):
    return jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), x.shape)


def _normal_sphere(s, x, _):
    return _normalize(x)


def _normal_ellipsoid(s, x, _):
    return _normalize(x / jnp.square(s))


def _normal_capsule(s, x, _):
    axis = jnp.stack([jnp.zeros_like(x[:, 0]), jnp.zeros_like(x[:, 0]), jnp.clip(x[:, 2], -s[:, 1], s[:, 1])], -1)
    return _normalize(x - axis)


def _normal_cylinder(s, x, _):
    rho = jnp.sqrt(x[:, 0] ** 2 + x[:, 1] ** 2)
    on_cap = (s[:, 1] - jnp.abs(x[:, 2])) * s[:, 0] < (s[:, 0] - rho) * s[:, 1]
    cap = jnp.stack([jnp.zeros_like(rho), jnp.zeros_like(rho), jnp.sign(x[:, 2])], -1)
    side = _normalize(x * jnp.array([1.0, 1.0, 0.0]))
    return jnp.where(on_cap[:, None], cap, side)


def _normal_box(s, x, _):
    axis = jnp.argmax(jnp.abs(x) / s, axis=-1)
    return jax.nn.one_hot(axis, 3) * jnp.sign(x)


def _normal_mesh(s, x, planes):
    # The face the ray entered through is the one the hit point lies on: the largest n.x - c.
    excess = jnp.sum(planes[..., :3] * x[:, None, :], axis=-1) - planes[..., 3]
    face = jnp.argmax(excess, axis=-1)
    return jnp.take_along_axis(planes[..., :3], face[:, None, None], axis=1)[:, 0]


_HIT = {PLANE: _hit_plane, SPHERE: _hit_sphere, CAPSULE: _hit_capsule, ELLIPSOID: _hit_ellipsoid,
        CYLINDER: _hit_cylinder, BOX: _hit_box, MESH: _hit_mesh}
_NORMAL = {PLANE: _normal_plane, SPHERE: _normal_sphere, CAPSULE: _normal_capsule, ELLIPSOID: _normal_ellipsoid,
           CYLINDER: _normal_cylinder, BOX: _normal_box, MESH: _normal_mesh}
SUPPORTED_TYPES = tuple(_HIT)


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
    planes: np.ndarray | None = None  # float32 [G, F, 4] (meshes)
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
            if gtype == PLANE:
                texels, meta = _plane_textures(m, ids)
                self._texels = jnp.asarray(texels)
                extra["tex_meta"] = np.asarray(meta, np.float32)
            self.groups.append(_Group(gtype, ids, m.geom_size[ids].astype(np.float32),
                                      rgba[ids, :3].astype(np.float32), **extra))
        # Per-geom tables (all geoms, indexed by geom id) for the winner of each ray.
        self._size = m.geom_size.astype(np.float32)
        self._type = m.geom_type.astype(np.int32)
        self._rgb = rgba[:, :3].astype(np.float32)
        self._tex_meta = np.zeros((m.ngeom, 5), np.float32)
        self._mesh_slot = np.zeros(m.ngeom, np.int32)
        self._planes = None
        for grp in self.groups:
            if grp.tex_meta is not None:
                self._tex_meta[grp.ids] = grp.tex_meta
            if grp.planes is not None:
                self._planes = grp.planes
                self._mesh_slot[grp.ids] = np.arange(len(grp.ids))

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

    def rays(self, data, camera: int | str, height: int, width: int, aspect: float | None = None):
        """Ray origin [3] and unit directions [H, W, 3] (world frame) through pixel centres.

        `aspect` is the image plane's width / height (default width / height);
        giving it separately renders a camera's field of view at an anisotropic
        resolution, e.g. a square camera at half width.
        """
        cam = self.camera_id(camera)
        aspect = width / height if aspect is None else aspect
        half = np.tan(np.deg2rad(self.fovy[cam]) / 2)
        v = (1.0 - 2.0 * (np.arange(height) + 0.5) / height) * half
        u = (2.0 * (np.arange(width) + 0.5) / width - 1.0) * half * aspect
        local = np.stack([np.broadcast_to(u[None, :], (height, width)), np.broadcast_to(v[:, None], (height, width)),
                          -np.ones((height, width))], -1)  # camera looks along its -z, y up
        local = jnp.asarray(local / np.linalg.norm(local, axis=-1, keepdims=True), jnp.float32)
        xmat = data.cam_xmat[cam].astype(jnp.float32)
        return data.cam_xpos[cam].astype(jnp.float32), local @ xmat.T

    # -- ray casting -----------------------------------------------------------

    def cast(self, data, origin, dirs):
        """Nearest hit of rays from one origin [3] along unit dirs [R, 3].

        Returns depth [R] (inf: no hit), geom id [R] (-1), world normal [R, 3]
        (facing the ray) and base colour [R, 3] in [0, 1].
        """
        num_rays = dirs.shape[0]
        best_t = jnp.full((num_rays,), _INF, jnp.float32)
        best_id = jnp.full((num_rays,), -1, jnp.int32)
        xpos = data.geom_xpos.astype(jnp.float32)
        xmat = data.geom_xmat.astype(jnp.float32)
        for grp in self.groups:
            pos, mat = xpos[grp.ids], xmat[grp.ids]  # [G, 3], [G, 3, 3]
            lo = _rmatvec(mat, origin[None] - pos)  # the origin in each geom's frame
            p = tuple(lo[:, i, None] for i in range(3))  # [G, 1]
            d = tuple(sum(mat[:, j, i, None] * dirs[None, :, j] for j in range(3)) for i in range(3))  # [G, R]
            s = tuple(jnp.asarray(grp.size[:, i, None]) for i in range(3))
            planes = None if grp.planes is None else jnp.asarray(grp.planes)[:, None]
            t = _HIT[grp.type](s, p, d, planes)  # [G, R]
            k = jnp.argmin(t, axis=0)
            tk = jnp.min(t, axis=0)
            closer = tk < best_t
            best_t = jnp.where(closer, tk, best_t)
            best_id = jnp.where(closer, jnp.asarray(grp.ids)[k], best_id)
        # Hit point, normal and colour of the one winning geom per ray: a single
        # gather per ray, and every present type's normal formula selected by type.
        hit = jnp.isfinite(best_t)
        gid = jnp.maximum(best_id, 0)
        mat = xmat[gid]  # [R, 3, 3]
        world = origin + jnp.where(hit, best_t, 0.0)[:, None] * dirs
        x = jnp.einsum("rji,rj->ri", mat, world - xpos[gid])  # local hit point
        size = jnp.asarray(self._size)[gid]
        gtype = jnp.asarray(self._type)[gid]
        planes = jnp.asarray(self._planes)[jnp.asarray(self._mesh_slot)[gid]] if self._planes is not None else None
        n_local = jnp.zeros_like(x)
        for grp in self.groups:
            n_local = jnp.where((gtype == grp.type)[:, None], _NORMAL[grp.type](size, x, planes), n_local)
        normal = jnp.einsum("rij,rj->ri", mat, n_local)
        rgb = jnp.asarray(self._rgb)[gid]
        if self._texels is not None:
            rgb = rgb * self._plane_texel(jnp.asarray(self._tex_meta)[gid], x)
        facing = jnp.sum(normal * dirs, axis=-1, keepdims=True) > 0
        normal = jnp.where(facing, -normal, normal)
        return best_t, best_id, normal, rgb

    def _plane_texel(self, meta, x):
        adr, w, h, sx, sy = (meta[:, i] for i in range(5))
        col = jnp.floor(jnp.mod(x[:, 0] * sx, 1.0) * w)
        row = jnp.floor(jnp.mod(x[:, 1] * sy, 1.0) * h)
        idx = adr + jnp.clip(row, 0, h - 1) * w + jnp.clip(col, 0, w - 1)
        texel = self._texels[idx.astype(jnp.int32)]
        return jnp.where((adr > 0)[:, None], texel, 1.0)

    def shade(self, dirs, t, normal, rgb):
        """Lambert-shaded uint8 colours [R, 3]; background where t is inf."""
        lt = self.lighting
        light = jnp.asarray(lt.direction, jnp.float32)
        light = light / jnp.linalg.norm(light)
        lambert = (lt.ambient + lt.headlight * jnp.maximum(-jnp.sum(normal * dirs, -1), 0.0)
                   + lt.diffuse * jnp.maximum(-normal @ light, 0.0))
        colour = rgb * lambert[:, None]
        up = 0.5 * (dirs[:, 2:3] + 1.0)
        sky = up * jnp.asarray(lt.sky_top) + (1.0 - up) * jnp.asarray(lt.sky_bottom)
        colour = jnp.where(jnp.isfinite(t)[:, None], colour, sky)
        return jnp.round(jnp.clip(colour, 0.0, 1.0) * 255.0).astype(jnp.uint8)

    def render(self, data, camera: int | str, height: int, width: int, aspect: float | None = None) -> Frame:
        """Renders one camera of one (un-batched) `mjx.Data`; `jax.vmap` it over envs."""
        origin, dirs = self.rays(data, camera, height, width, aspect)
        flat = dirs.reshape(-1, 3)
        t, geom, normal, rgb = self.cast(data, origin, flat)
        pixels = self.shade(flat, t, normal, rgb)
        return Frame(rgb=pixels.reshape(height, width, 3), depth=t.reshape(height, width),
                     segmentation=geom.reshape(height, width))
