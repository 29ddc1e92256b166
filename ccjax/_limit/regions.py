"""Partial meshes: some faces of a mesh as a mesh of their own, and refinement that follows a shrinking region.

Exact evaluation refines only where it must (near semi-sharp features, which vanish after up to 10 levels,
and around irregular vertices): refining a whole cage 10 times is out of the question, so each level keeps
just the faces near the faces still to be refined. `submesh` cuts faces out of a mesh, with their tags;
`refine_region` refines a partial mesh once and keeps the children of the faces of interest with two rings of
faces around them.

Why two rings suffice: call `X` the faces of interest of a level and `ring_j(X)` the faces within `j` rings
(faces sharing a vertex with `ring_(j-1)`). If the partial mesh is `ring_2(X)` and its vertices are exact,
refinement gives exact child vertices on the children of `ring_1(X)` (their vertex points see complete rings
of exact vertices, their edge points complete pairs of faces), and these children are complete (no face of
the true mesh around them is missing). Since one parent ring is two child rings,
`ring_2(children(X)) ⊆ children(ring_1(X))`: the next partial mesh `ring_2(X')`, `X' ⊆ children(X)`, is again
exact and its `ring_1(X')` complete. So faces of interest always see the true mesh: their patches, rules and
tags are those of the full refinement. Vertices of the partial mesh outside that zone are wrong (they see an
artificial boundary) and are never used.
"""

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from jaxtyping import Bool, Int

from .._refinement.refine import refine
from .._topology.mesh import Mesh

__all__ = ["Region", "face_corners", "faces_touching", "refine_region", "ring", "scatter_max", "scatter_min", "submesh"]


def face_corners(mesh: Mesh, faces: Int[np.ndarray, " k"]) -> Int[np.ndarray, " n"]:
    """The corners of `faces`, face after face, in each face's order."""
    faces = np.asarray(faces, dtype=np.int64)
    sizes = mesh.face_sizes[faces]
    start = np.repeat(mesh.face_offsets[faces] - np.cumsum(sizes) + sizes, sizes)
    return start + np.arange(int(sizes.sum()))


def scatter_max(n: int, index: Int[np.ndarray, " k"], values: np.ndarray, fill) -> np.ndarray:
    """`(n,)`: the largest of `values` at each `index` (`fill` where none); `np.maximum.at`, vectorised."""
    out = np.full(n, fill, dtype=np.result_type(values, np.asarray(fill)))
    order = np.argsort(values, kind="stable")
    out[index[order]] = values[order]  # the last (largest) write wins
    return out


def scatter_min(n: int, index: Int[np.ndarray, " k"], values: np.ndarray, fill) -> np.ndarray:
    """`(n,)`: the smallest of `values` at each `index` (`fill` where none); `np.minimum.at`, vectorised."""
    out = np.full(n, fill, dtype=np.result_type(values, np.asarray(fill)))
    order = np.argsort(values, kind="stable")[::-1]
    out[index[order]] = values[order]  # the last (smallest) write wins
    return out


def faces_touching(mesh: Mesh, vertices: Bool[np.ndarray, " n_vertices"]) -> Bool[np.ndarray, " n_faces"]:
    """`(n_faces,)` bool: faces with a vertex in the mask `vertices`."""
    return np.bincount(mesh.corner_face, weights=vertices[mesh.face_verts], minlength=mesh.n_faces) > 0


def ring(mesh: Mesh, faces: Bool[np.ndarray, " n_faces"], rings: int) -> Bool[np.ndarray, " n_faces"]:
    """`(n_faces,)` bool: the faces within `rings` rings of the faces in the mask `faces` (sharing a vertex)."""
    faces = np.asarray(faces, dtype=bool)
    for _ in range(rings):
        vertices = np.zeros(mesh.n_vertices, dtype=bool)
        vertices[mesh.face_verts[faces[mesh.corner_face]]] = True
        faces = faces | faces_touching(mesh, vertices)
    return faces


def submesh(mesh: Mesh, faces: Int[np.ndarray, " k"]) -> tuple[Mesh, Int[np.ndarray, " n_sub_vertices"]]:
    """Faces of `mesh` as a mesh of their own, with the crease and corner tags and the options of `mesh`.

    Vertices are renumbered in increasing order of their ids in `mesh`; face `i` is `faces[i]`, with its
    corners in order (corner `j` of the submesh is corner `face_corners(mesh, faces)[j]`). Holes are not
    carried (they change no stencil). Where the faces leave a vertex with two separate fans the submesh is
    not manifold there; refinement still works (those vertices are outside any exact region).

    **Returns:** `(sub, vertex)`: the submesh and the `mesh` id of each of its vertices.
    """
    faces = np.asarray(faces, dtype=np.int64)
    verts = mesh.face_verts[face_corners(mesh, faces)]
    vertex, local = np.unique(verts, return_inverse=True)
    sizes = mesh.face_sizes[faces]
    options = dict(boundary=mesh.boundary, crease_method=mesh.crease_method, triangle_rule=mesh.triangle_rule)
    bare = Mesh.unchecked(local.reshape(-1), sizes, len(vertex), **options)
    edge_sharpness = vertex_sharpness = None
    if mesh.edge_sharpness.any():
        edge_sharpness = mesh.edge_sharpness[mesh.edge_index(vertex[bare.edges])]
        edge_sharpness = edge_sharpness if edge_sharpness.any() else None
    if mesh.vertex_sharpness.any():
        vertex_sharpness = mesh.vertex_sharpness[vertex]
        vertex_sharpness = vertex_sharpness if vertex_sharpness.any() else None
    if edge_sharpness is None and vertex_sharpness is None:
        return bare, vertex
    relations = {"edge_keys": bare.edge_keys, "corner_edge": bare.corner_edge}
    sub = Mesh.unchecked(
        bare.face_verts, sizes, len(vertex), edge_sharpness=edge_sharpness, vertex_sharpness=vertex_sharpness,
        relations=relations, **options,
    )
    return sub, vertex


class Region(NamedTuple):
    """A partial refinement (`refine_region`).

    **Attributes:** `mesh`, the partial child; `stencils`, `(n_vertices, n_parent_vertices)` CSR rows of its
    vertices from the parent's; `faces`, the ids of its faces in the full child of the parent (child face `c`
    belongs to parent corner `c`); `children`, the positions in `faces` of the children of the faces of
    interest, face after face; `vertices`, the ids of its vertices in the full child (the vertex point of
    parent vertex `i` is full-child vertex `i`).
    """

    mesh: Mesh
    stencils: sp.csr_array
    faces: Int[np.ndarray, " n_faces"]
    children: Int[np.ndarray, " n_children"]
    vertices: Int[np.ndarray, " n_vertices"]


def refine_region(mesh: Mesh, faces: Int[np.ndarray, " k"], rings: int = 2) -> Region:
    """Refines a (partial) mesh once and keeps the children of `faces` with `rings` rings of faces around them.

    **Arguments:** `mesh`; `faces`, the faces of interest; `rings`, the margin (2 keeps the kept region exact,
    see the module docstring).

    **Returns:** a `Region`.
    """
    full, stencils = refine(mesh)
    children = face_corners(mesh, faces)
    mask = np.zeros(full.n_faces, dtype=bool)
    mask[children] = True
    keep = np.flatnonzero(ring(full, mask, rings))
    child, vertex = submesh(full, keep)
    position = np.full(full.n_faces, -1, dtype=np.int64)
    position[keep] = np.arange(len(keep))
    return Region(child, sp.csr_array(stencils[vertex]), keep, position[children], vertex)
