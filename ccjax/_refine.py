"""One level of Catmull-Clark refinement: the child mesh and the stencil matrix from parent to child.

Child vertex order (stable, documented): first the `n_vertices` vertex points (the child of parent vertex
`i` keeps index `i`), then one face point per parent face (`n_vertices + f`), then one edge point per parent
edge in `mesh.edges` order (`n_vertices + n_faces + e`).

Child face order: parent corner `c` (of face `f`, at vertex `v`) becomes child quad `c`, with vertices
`(vertex point of v, edge point of c's outgoing edge, face point of f, edge point of c's incoming edge)`.
So the children of face `f` are `face_offsets[f]:face_offsets[f + 1]`, and each child quad starts at the
parent corner it belongs to.
"""

import numpy as np
import scipy.sparse as sp

from ._mesh import Mesh

__all__ = ["refine", "child_faces"]


def refine(mesh: Mesh) -> tuple[Mesh, sp.csr_array]:
    """Refines `mesh` once.

    **Returns:** `(child, stencils)`: the child `Mesh` and a `(n_child_vertices, n_vertices)` CSR matrix
    with `child_positions = stencils @ positions`.
    """
    _check_supported(mesh)
    face_points = face_point_stencils(mesh)
    stencils = sp.vstack(
        [vertex_point_stencils(mesh, face_points), face_points, edge_point_stencils(mesh, face_points)],
        format="csr",
    )
    stencils.sum_duplicates()
    return child_mesh(mesh), sp.csr_array(stencils)


def _check_supported(mesh: Mesh) -> None:
    unsupported = []
    if mesh.boundary == "none" and mesh.is_boundary_edge.any():
        unsupported.append('boundary="none" (VTX_BOUNDARY_NONE) on a mesh with boundary edges')
    if mesh.edge_sharpness.any():
        unsupported.append(f"edge creases ({np.count_nonzero(mesh.edge_sharpness)} sharp edges)")
    if mesh.vertex_sharpness.any():
        unsupported.append(f"corner sharpness ({np.count_nonzero(mesh.vertex_sharpness)} sharp vertices)")
    if mesh.holes.any():
        unsupported.append(f"holes ({np.count_nonzero(mesh.holes)} faces)")
    if mesh.triangle_rule == "smooth" and (mesh.face_sizes == 3).any():
        unsupported.append('triangle_rule="smooth"')
    if unsupported:
        raise NotImplementedError("ccjax refinement does not support yet: " + "; ".join(unsupported))


def face_point_stencils(mesh: Mesh) -> sp.csr_array:
    """`(n_faces, n_vertices)`: each face point is the average of its face's vertices."""
    weights = 1.0 / mesh.face_sizes[mesh.corner_face]
    return sp.csr_array((weights, (mesh.corner_face, mesh.face_verts)), shape=(mesh.n_faces, mesh.n_vertices))


def _edge_midpoints(mesh: Mesh) -> sp.csr_array:
    """`(n_edges, n_vertices)`: the midpoint of each edge."""
    rows = np.repeat(np.arange(mesh.n_edges), 2)
    return sp.csr_array((np.full(rows.size, 0.5), (rows, mesh.edges.ravel())), shape=(mesh.n_edges, mesh.n_vertices))


def edge_point_stencils(mesh: Mesh, face_points: sp.csr_array) -> sp.csr_array:
    """`(n_edges, n_vertices)`: smooth edge points `(a + b + F1 + F2) / 4`; boundary edge points are midpoints."""
    edge_face = sp.csr_array(
        (np.ones(mesh.n_corners), (mesh.corner_edge, mesh.corner_face)), shape=(mesh.n_edges, mesh.n_faces)
    )
    interior = (~mesh.is_boundary_edge).astype(np.float64)
    midpoint_weight = np.where(mesh.is_boundary_edge, 1.0, 0.5)
    return _row_scale(midpoint_weight) @ _edge_midpoints(mesh) + _row_scale(0.25 * interior) @ (edge_face @ face_points)


def vertex_point_stencils(mesh: Mesh, face_points: sp.csr_array) -> sp.csr_array:
    """`(n_vertices, n_vertices)`: the vertex points.

    Interior vertices of valence `n`: `F/n + 2M/n + (n-3)P/n` (`F` the average of the adjacent face points,
    `M` of the incident edge midpoints). Boundary vertices: `(a + 6P + b)/8` with `a, b` their boundary
    neighbours; with `boundary="edge_and_corner"`, vertices with a single face stay put. Isolated vertices
    stay put.
    """
    n_verts = mesh.n_vertices
    valence = mesh.vertex_valence.astype(np.float64)
    interior = (~mesh.is_boundary_vertex) & (mesh.vertex_n_faces > 0)
    inv_n2 = np.where(interior, 1.0 / np.maximum(valence, 1.0) ** 2, 0.0)
    vertex_face = sp.csr_array(
        (np.ones(mesh.n_corners), (mesh.face_verts, mesh.corner_face)), shape=(n_verts, mesh.n_faces)
    )
    edge_ids = np.repeat(np.arange(mesh.n_edges), 2)
    vertex_edge = sp.csr_array((np.ones(edge_ids.size), (mesh.edges.ravel(), edge_ids)), shape=(n_verts, mesh.n_edges))
    smooth = _row_scale(inv_n2) @ (vertex_face @ face_points + 2.0 * (vertex_edge @ _edge_midpoints(mesh)))
    self_weight = np.where(interior, (valence - 3.0) / np.maximum(valence, 1.0), 1.0)

    boundary_edges = mesh.edges[mesh.is_boundary_edge]
    crease_rows = np.concatenate([boundary_edges[:, 0], boundary_edges[:, 1]])
    crease_cols = np.concatenate([boundary_edges[:, 1], boundary_edges[:, 0]])
    crease = mesh.is_boundary_vertex.copy()
    if mesh.boundary == "edge_and_corner":
        crease &= mesh.vertex_n_faces > 1
    self_weight = np.where(crease, 0.75, self_weight)
    keep = crease[crease_rows]
    neighbours = sp.csr_array(
        (np.full(keep.sum(), 0.125), (crease_rows[keep], crease_cols[keep])), shape=(n_verts, n_verts)
    )
    return smooth + neighbours + sp.diags_array(self_weight, format="csr")


def _row_scale(weights: np.ndarray) -> sp.dia_array:
    return sp.diags_array(np.asarray(weights, dtype=np.float64), format="csr")


def child_faces(mesh: Mesh) -> np.ndarray:
    """`(n_corners, 4)` int64: the child quads, one per parent corner (see the module docstring)."""
    face_point = mesh.n_vertices + mesh.corner_face
    edge_base = mesh.n_vertices + mesh.n_faces
    return np.stack(
        [
            mesh.face_verts,
            edge_base + mesh.corner_edge,
            face_point,
            edge_base + mesh.corner_edge[mesh.corner_prev],
        ],
        axis=1,
    )


def child_mesh(mesh: Mesh) -> Mesh:
    """The refined topology (all quads), with tags carried to the children."""
    faces = child_faces(mesh)
    n_child = mesh.n_vertices + mesh.n_faces + mesh.n_edges
    return Mesh._trusted(
        faces.reshape(-1),
        np.full(mesh.n_corners, 4, dtype=np.int64),
        n_child,
        holes=mesh.holes[mesh.corner_face] if mesh.holes.any() else None,
        boundary=mesh.boundary,
        crease_method=mesh.crease_method,
        triangle_rule=mesh.triangle_rule,
    )
