"""One MJX model that can hold any triplet: `--env.triplet 0`.

MJX (impl "jax") compiles collisions per pair of geom types and per mesh,
with static array shapes, so the triplets cannot swap geoms inside one
compiled program. The mixture scene (envs.stack.scene.build_mixture_mjcf)
therefore gives every triplet the same structure: three object slots, each
colliding through one convex mesh (boxes become 8-vertex meshes), red's pads
touching an invisible box, and the same 12 contact pairs as a single triplet.
The triplets differ only in numbers: mesh vertices, geom frames and sizes,
masses and inertias. `Mixture` compiles one variant of that scene per
triplet and keeps

  * `model`, the variant whose mass-matrix sparsity pattern contains every
    other's (MJX's dense mass matrix is masked by that pattern, and bodies
    whose inertia frame is their body frame drop entries from it);
  * `per_triplet`, every model array that differs between the variants,
    stacked on a leading triplet axis; the collision meshes are padded to a
    common size first (repeated vertices, faces and edges, which the convex
    collider's max / argmax searches never prefer over the originals).

`model_for(index)` puts one triplet's numbers into the model. Under `vmap`
the index is per env, so each env steps its own triplet: the collision work
is that of one triplet whose three objects are all meshes of the largest
vertex, face and edge counts among the five.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs.stack import scene


def _pad_axis(x: np.ndarray, size: int, axis: int, mode: str) -> np.ndarray:
    """Pads `axis` of `x` to `size`: mode "first" repeats element 0, "edge" repeats the last one."""
    missing = size - x.shape[axis]
    if missing <= 0:
        return x
    pick = 0 if mode == "first" else x.shape[axis] - 1
    extra = np.repeat(np.take(x, [pick], axis=axis), missing, axis=axis)
    return np.concatenate([x, extra], axis=axis)


def _pad_convex(meshes: list) -> list:
    """The same ConvexMesh of each variant, padded to common shapes (see the module docstring)."""
    arrays = [{k: np.asarray(getattr(m, k)) for k in ("vert", "face", "face_normal", "edge", "edge_face_normal")}
              for m in meshes]
    nvert = max(a["vert"].shape[0] for a in arrays)
    nface = max(a["face"].shape[0] for a in arrays)
    nfv = max(a["face"].shape[1] for a in arrays)
    nedge = max(a["edge"].shape[0] for a in arrays)
    out = []
    for m, a in zip(meshes, arrays):
        face = _pad_axis(_pad_axis(a["face"], nfv, 1, "edge"), nface, 0, "first")  # as MJX pads polygon faces
        out.append(m.replace(
            vert=jnp.asarray(_pad_axis(a["vert"], nvert, 0, "first")),
            face=jnp.asarray(face),
            face_normal=jnp.asarray(_pad_axis(a["face_normal"], nface, 0, "first")),
            edge=jnp.asarray(_pad_axis(a["edge"], nedge, 0, "first")),
            edge_face_normal=jnp.asarray(_pad_axis(a["edge_face_normal"], nedge, 0, "first")),
        ))
    return out


def _pattern(m: mujoco.MjModel) -> set:
    rows = np.repeat(np.arange(m.nv), m.M_rownnz)
    return set(zip(rows.tolist(), m.M_colind.tolist()))


class Mixture:
    """The per-triplet variants of the mixture scene as one model plus stacked per-triplet arrays."""

    def __init__(self, triplets: dict, *physics):
        self.ids = tuple(triplets)
        mj_models = [mujoco.MjModel.from_xml_string(scene.build_mixture_mjcf(triplets, t, *physics))
                     for t in self.ids]
        patterns = [_pattern(m) for m in mj_models]
        base = max(range(len(mj_models)), key=lambda i: len(patterns[i]))
        if not all(p <= patterns[base] for p in patterns):
            raise RuntimeError("the mixture variants' mass-matrix sparsity patterns have no common superset")
        red = mujoco.mj_name2id(mj_models[0], mujoco.mjtObj.mjOBJ_BODY, "red")
        self.red_mass = np.array([m.body_mass[red] for m in mj_models])  # [K] kg
        self.mj_model = mj_models[base]
        self.model = mjx.put_model(self.mj_model, impl="jax")
        models = [mjx.put_model(m, impl="jax") for m in mj_models]

        # Collision meshes: the mesh ids of the three object slots' collision geoms.
        m = self.mj_model
        self._mesh_ids = [int(m.geom_dataid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, c)]) for c in scene.OBJECTS]
        self._convex = {}
        for i in self._mesh_ids:
            padded = _pad_convex([x._impl.mesh_convex[i] for x in models])
            self._convex[i] = jax.tree.map(lambda *xs: jnp.stack(xs), *padded)

        # Every other array that differs between the variants (same shapes: the structure is shared).
        # Arrays of other shapes belong to the meshes (vertex lists for ray casting), unused by the step.
        base_leaves, self._treedef = jax.tree_util.tree_flatten(self.model)
        all_leaves = [jax.tree_util.tree_leaves(x) for x in models]
        self._base_leaves = base_leaves
        self._varying = {}
        for j, leaf in enumerate(base_leaves):
            values = [np.asarray(ls[j]) for ls in all_leaves]
            if all(v.shape == values[0].shape for v in values) and any(not np.array_equal(v, values[0]) for v in values):
                self._varying[j] = jnp.asarray(np.stack(values))

    def model_for(self, index) -> mjx.Model:
        """The model of triplet `self.ids[index]` (index: int32 scalar, traced or not)."""
        leaves = list(self._base_leaves)
        for j, stacked in self._varying.items():
            leaves[j] = stacked[index]
        model = jax.tree_util.tree_unflatten(self._treedef, leaves)
        convex = list(model._impl.mesh_convex)
        for i, stacked in self._convex.items():
            convex[i] = jax.tree.map(lambda x: x[index], stacked)
        return model.tree_replace({"_impl.mesh_convex": tuple(convex)})
