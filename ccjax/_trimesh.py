"""Interop with `trimesh.Trimesh` (triangle meshes): conversion both ways."""

import numpy as np

from ._mesh import Mesh

__all__ = ["from_trimesh", "to_trimesh", "triangulate"]


def triangulate(mesh: Mesh) -> np.ndarray:
    """`(n_corners - 2 n_faces, 3)` int64: each face split into a fan of triangles from its first corner."""
    n_tris = mesh.face_sizes - 2
    tri_face = np.repeat(np.arange(mesh.n_faces), n_tris)
    local = np.arange(len(tri_face)) - np.repeat(np.cumsum(n_tris) - n_tris, n_tris)
    first = mesh.face_offsets[tri_face]
    corners = np.stack([first, first + local + 1, first + local + 2], axis=1)
    return mesh.face_verts[corners]


def to_trimesh(mesh: Mesh, positions):
    """A `trimesh.Trimesh` of `mesh` with `positions (n_vertices, 3)`; polygons become triangle fans.

    Vertices keep their indices (no merging or reordering); faces tagged as holes are left out.
    """
    import trimesh

    visible = mesh.without_holes()
    return trimesh.Trimesh(vertices=np.asarray(positions, dtype=np.float64), faces=triangulate(visible), process=False)


def from_trimesh(tm, **tags) -> tuple[Mesh, np.ndarray]:
    """`(Mesh, positions (n_vertices, 3))` of a `trimesh.Trimesh` (its triangles as faces)."""
    faces = np.asarray(tm.faces, dtype=np.int64).reshape(-1, 3)
    positions = np.asarray(tm.vertices, dtype=np.float64)
    return Mesh(faces, len(positions), **tags), positions
