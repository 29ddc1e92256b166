"""Interop with `trimesh.Trimesh` (triangle meshes): conversion both ways."""

import numpy as np
from jaxtyping import Float

from .._topology.mesh import Mesh

__all__ = ["from_trimesh", "to_trimesh"]


def to_trimesh(mesh: Mesh, positions: Float[np.ndarray, "n_vertices 3"]) -> "trimesh.Trimesh":
    """A `trimesh.Trimesh` of `mesh` with `positions (n_vertices, 3)`; polygons become triangle fans.

    Vertices keep their indices (no merging or reordering); faces tagged as holes are left out.
    """
    import trimesh

    visible = mesh.without_holes()
    return trimesh.Trimesh(vertices=np.asarray(positions, dtype=np.float64), faces=visible.triangles(), process=False)


def from_trimesh(tm: "trimesh.Trimesh", **tags) -> tuple[Mesh, Float[np.ndarray, "n_vertices 3"]]:
    """`(Mesh, positions (n_vertices, 3))` of a `trimesh.Trimesh` (its triangles as faces)."""
    faces = np.asarray(tm.faces, dtype=np.int64).reshape(-1, 3)
    positions = np.asarray(tm.vertices, dtype=np.float64)
    return Mesh(faces, len(positions), **tags), positions
