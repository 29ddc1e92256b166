"""One level of Catmull-Clark refinement: the child mesh and the stencil matrix from parent to child.

Child vertex order (stable, documented): first the `n_vertices` vertex points (the child of parent vertex
`i` keeps index `i`), then one face point per parent face (`n_vertices + f`), then one edge point per parent
edge in `mesh.edges` order (`n_vertices + n_faces + e`).

Child face order: parent corner `c` (of face `f`, at vertex `v`) becomes child quad `c`, with vertices
`(vertex point of v, edge point of c's outgoing edge, face point of f, edge point of c's incoming edge)`.
So the children of face `f` are `face_offsets[f]:face_offsets[f + 1]`, and each child quad starts at the
parent corner it belongs to.

Rules (OpenSubdiv's `Sdc` Catmark scheme, see `_rules.py` for the crease arithmetic):

- Face points: the average of the face's vertices.
- Edge points: smooth `(a + b + F1 + F2) / 4`, the midpoint on sharp edges (boundary edges are infinitely
  sharp); a semi-sharp edge of sharpness `s` whose children become smooth blends `s * midpoint + (1 - s) *
  smooth`. With `triangle_rule="smooth"`, an edge next to triangles weights each face point
  `(w1 + w2) / 2` (`w = 0.47` for a triangle, 1/4 otherwise) and each end `(1 - (w1 + w2)) / 2`.
- Vertex points: by the vertex's `Rule`: smooth/dart `((n - 2) v + (sum of neighbours + sum of face points) / n) / n`,
  crease `(a + 6 v + b) / 8` along its two sharp edges, corner `v`; blended with the child's rule when the
  rule changes (a sharpness decays to zero). Isolated vertices are copied.
- Boundaries: `"edge_only"` sharpens boundary edges (boundary vertices get the crease rule); `"edge_and_corner"`
  also makes vertices with one face and two edges infinitely sharp corners; `"none"` refines exactly as
  `"edge_only"` but, as OpenSubdiv's `VTX_BOUNDARY_NONE`, marks as holes every face at a boundary vertex
  that has an incident boundary edge not tagged infinitely sharp (see `effective_holes`).
- Holes do not change any stencil (OpenSubdiv's uniform refinement also refines and interpolates them);
  the children of a hole face are holes (`child.holes`), and `Mesh.without_holes()` drops them.

The child carries the refined tags: edge sharpness in the child's `edges` order (halves of parent edges get
the decayed sharpness, edges inside parent faces 0), vertex sharpness decayed (0 on face and edge points),
and the hole mask, so refining repeatedly follows semi-sharp creases across levels. Meshes without creases,
corners or smooth triangles take a fast path that derives every rule from the topology alone.

Speed: the stencil matrix is written straight into its CSR arrays (no sparse products or COO sorting), and
the child `Mesh` gets its edge, twin and vertex relations derived from the parent's on first use
(`Mesh.unchecked(relations=...)`), without sorting; so the last level of a hierarchy never pays for tables
nobody reads.
"""

import functools
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from jaxtyping import Float, Int, UInt8

from .._errors import InputError
from .._topology.mesh import Mesh, effective_holes, offsets_from_counts
from .rules import (
    INFINITE_SHARPNESS,
    Rule,
    child_edge_sharpness,
    decrement_sharpness,
    fractional_weights,
    incidences,
    vertex_rules,
)

__all__ = ["StencilMasks", "child_faces", "child_mesh", "refine", "stencil_masks", "stencils", "vertex_rules_of"]

SMOOTH_TRIANGLE_FACE_WEIGHT = 0.47  # OpenSubdiv's CATMARK_SMOOTH_TRI_EDGE_WEIGHT (from Hbr)


class StencilMasks(NamedTuple):
    """The coefficients of one level's rules, per edge and per vertex (what the stencils are made of).

    An edge point is `end[e] * (a + b) + face[e] * (sum of the face points of e's faces)`. A vertex point is
    `smooth[v] * ((n - 2) v + (sum of neighbours + sum of face points) / n) / n + self_weight[v] * v`
    (`n` the valence) plus `crease_weights[i] * crease_cols[i]` in rows `crease_rows[i]`. Face points are the
    averages of their faces' vertices.
    """

    end: Float[np.ndarray, " n_edges"]
    face: Float[np.ndarray, " n_edges"]
    smooth: Float[np.ndarray, " n_vertices"]
    self_weight: Float[np.ndarray, " n_vertices"]
    crease_rows: Int[np.ndarray, " k"]
    crease_cols: Int[np.ndarray, " k"]
    crease_weights: Float[np.ndarray, " k"]


def refine(mesh: Mesh) -> tuple[Mesh, sp.csr_array]:
    """Refines `mesh` once.

    **Returns:** `(child, stencils)`: the child `Mesh` and a `(n_child_vertices, n_vertices)` CSR matrix
    with `child_positions = stencils @ positions`.
    """
    if not isinstance(mesh, Mesh):
        raise InputError(f"refine takes a ccjax.Mesh, got {type(mesh).__name__}")
    creases = _Creases(mesh) if _has_crease_rules(mesh) else None
    return child_mesh(mesh, creases), _assemble(mesh, _masks(mesh, creases))


def stencils(mesh: Mesh) -> sp.csr_array:
    """The `(n_child_vertices, n_vertices)` CSR stencil matrix of one refinement of `mesh` (no child mesh)."""
    return _assemble(mesh, stencil_masks(mesh))


def stencil_masks(mesh: Mesh, *, sharp: bool | None = None) -> StencilMasks:
    """The per-edge and per-vertex coefficients of `mesh`'s refinement rules (see `StencilMasks`).

    `sharp=False` promises that `mesh` has no edge or vertex sharpness (e.g. a refinement of a mesh without
    any), which spares building its all-zero sharpness arrays.
    """
    if sharp is False:
        crease_rules = mesh.triangle_rule == "smooth" and bool((mesh.face_sizes == 3).any())
    else:
        crease_rules = _has_crease_rules(mesh)
    return _masks(mesh, _Creases(mesh) if crease_rules else None)


def _masks(mesh: Mesh, creases: "_Creases | None") -> StencilMasks:
    if creases is not None:
        edge_masks, vertex_masks = creases.edge_masks(), creases.vertex_masks()
    else:
        edge_masks, vertex_masks = _topological_edge_masks(mesh), _topological_vertex_masks(mesh)
    smooth, self_weight, (rows, cols, weights) = vertex_masks
    return StencilMasks(*edge_masks, smooth, self_weight, rows, cols, weights)


def vertex_rules_of(mesh: Mesh) -> UInt8[np.ndarray, " n_vertices"]:
    """`(V,)` uint8: the `Rule` OpenSubdiv applies to each vertex of `mesh` (its sharpness and sharp incident
    edges, with boundary edges infinitely sharp and `"edge_and_corner"` corners sharpened). Isolated
    vertices are `CORNER` (they are copied)."""
    creases = _Creases(mesh)
    vertex, _, edge = incidences(mesh.edges)
    count = np.bincount(vertex, weights=creases.edge[edge] > 0, minlength=mesh.n_vertices)
    rules = vertex_rules(creases.vertex, count)
    return np.where(mesh.vertex_n_faces == 0, np.uint8(Rule.CORNER), rules)


def _has_crease_rules(mesh: Mesh) -> bool:
    """Whether any rule depends on sharpness or the triangle option (else the topology decides)."""
    smooth_triangles = mesh.triangle_rule == "smooth" and bool((mesh.face_sizes == 3).any())
    return smooth_triangles or bool(mesh.edge_sharpness.any() or mesh.vertex_sharpness.any())


# ------------------------------------------------------------------------------------------------- masks
#
# An edge mask is `(end_weight (E,), face_weight (E,))`: the edge point is `end_weight * (a + b) + face_weight
# * (F1 + F2)`. A vertex mask is `(smooth (V,), self_weight (V,), (rows, cols, weights))`: the vertex point
# is `smooth * (smooth rule) + self_weight * v`, plus crease neighbours `weights` of vertices `cols` in rows.


def _smooth_edge_weights(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """`(end_weight, face_weight)` of the smooth edge rule, `(E,)` each (triangle option included)."""
    if mesh.triangle_rule != "smooth" or not (mesh.face_sizes == 3).any():
        return np.full(mesh.n_edges, 0.25), np.full(mesh.n_edges, 0.25)
    is_triangle = mesh.face_sizes[mesh.corner_face] == 3
    triangles = np.bincount(mesh.corner_edge, weights=is_triangle, minlength=mesh.n_edges)
    interior = mesh.edge_n_faces == 2
    face = np.where(interior, 0.25 + 0.5 * (SMOOTH_TRIANGLE_FACE_WEIGHT - 0.25) * triangles, 0.25)
    return 0.5 * (1.0 - 2.0 * face), face


def _topological_edge_masks(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    boundary = mesh.is_boundary_edge
    return np.where(boundary, 0.5, 0.25), np.where(boundary, 0.0, 0.25)


def _topological_vertex_masks(mesh: Mesh):
    boundary = mesh.is_boundary_vertex
    corner = boundary & _sharpened_corners(mesh)
    crease = boundary & ~corner
    isolated = mesh.vertex_n_faces == 0
    smooth = (~boundary & ~isolated).astype(np.float64)
    vertex, other, _ = incidences(mesh.edges[mesh.is_boundary_edge])
    keep = crease[vertex]
    crease_entries = (vertex[keep], other[keep], np.full(np.count_nonzero(keep), 0.125))
    return smooth, 0.75 * crease + corner + isolated, crease_entries


def _sharpened_corners(mesh: Mesh) -> np.ndarray:
    """`(V,)` bool: vertices `"edge_and_corner"` makes infinitely sharp (one face, two edges)."""
    if mesh.boundary != "edge_and_corner":
        return np.zeros(mesh.n_vertices, dtype=bool)
    return (mesh.vertex_n_faces == 1) & (mesh.vertex_valence == 2)


class _Creases:
    """The sharpness of one level as the rules see it, and what it decays to in the child.

    `edge`/`vertex` are the effective parent sharpness (boundary edges and sharpened corners infinite);
    `child_edge (E, 2)` the sharpness of each edge's half at end `j`, `child_vertex` the vertex points'.
    """

    def __init__(self, mesh: Mesh):
        self.mesh = mesh
        self.edge = np.where(mesh.is_boundary_edge, INFINITE_SHARPNESS, mesh.edge_sharpness)
        self.vertex = np.where(_sharpened_corners(mesh), INFINITE_SHARPNESS, mesh.vertex_sharpness)
        self.child_edge = child_edge_sharpness(self.edge, mesh.edges, mesh.n_vertices, mesh.crease_method)
        self.child_vertex = decrement_sharpness(self.vertex)

    def edge_masks(self) -> tuple[np.ndarray, np.ndarray]:
        smooth_end, smooth_face = _smooth_edge_weights(self.mesh)
        s = self.edge
        child_is_crease = (self.child_edge > 0.0).all(axis=1)
        sharp = s > 0.0
        blend = np.where(child_is_crease, 1.0, s)  # weight of the midpoint rule (unclamped, as OpenSubdiv)
        end = np.where(sharp, 0.5 * blend + (1.0 - blend) * smooth_end, smooth_end)
        face = np.where(sharp, (1.0 - blend) * smooth_face, smooth_face)
        return end, face

    def vertex_masks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        mesh = self.mesh
        vertex, other, edge = incidences(mesh.edges)
        parent_sharp = self.edge[edge]
        child_sharp = self.child_edge.reshape(-1)
        n = mesh.n_vertices
        parent_rule = vertex_rules(self.vertex, np.bincount(vertex, weights=parent_sharp > 0, minlength=n))
        child_rule = vertex_rules(self.child_vertex, np.bincount(vertex, weights=child_sharp > 0, minlength=n))
        transition = fractional_weights(self.vertex, self.child_vertex, vertex, parent_sharp, child_sharp)

        smooth_like = np.uint8(Rule.SMOOTH | Rule.DART)
        parent_smooth = (parent_rule & smooth_like) != 0
        same = parent_rule == child_rule
        parent_weight = np.where(parent_smooth, 0.0, np.where(same, 1.0, transition))
        child_weight = np.where(parent_smooth | same, 0.0, 1.0 - transition)
        isolated = mesh.vertex_n_faces == 0

        smooth = np.where(parent_smooth, 1.0, np.where((child_rule & smooth_like) != 0, child_weight, 0.0))
        smooth = np.where(isolated, 0.0, smooth)
        crease_parent = np.where(parent_rule == Rule.CREASE, parent_weight, 0.0)
        crease_child = np.where(child_rule == Rule.CREASE, child_weight, 0.0)
        corner = np.where(parent_rule == Rule.CORNER, parent_weight, 0.0)
        corner += np.where(child_rule == Rule.CORNER, child_weight, 0.0)
        self_weight = np.where(isolated, 1.0, 0.75 * (crease_parent + crease_child) + corner)  # copied
        incidence_weight = 0.125 * (
            np.where(parent_sharp > 0, crease_parent[vertex], 0.0)
            + np.where(child_sharp > 0, crease_child[vertex], 0.0)
        )
        keep = np.flatnonzero(incidence_weight)
        return smooth, self_weight, (vertex[keep], other[keep], incidence_weight[keep])

    def child_edge_tags(self) -> np.ndarray:
        """`(E, 2)` sharpness stored on the child halves: decayed, boundary halves from the user's value."""
        on_boundary = self.mesh.is_boundary_edge
        user = decrement_sharpness(self.mesh.edge_sharpness)
        return np.where(on_boundary[:, None], user[:, None], self.child_edge)


# ---------------------------------------------------------------------------------------------- assembly


def _face_corner_slots(mesh: Mesh, first: int, skip_last: int):
    """Yields `(slot, source, target)` for `slot = 0, 1, ...`: the corners `source` (`None`: all corners)
    whose face has a corner `first + slot` steps further that is not among its last `skip_last`, and that
    corner `target`; so each corner gets the corners `first .. k - 1 - skip_last` steps after it."""
    if (mesh.face_sizes == 4).all():
        steps = {2: mesh.corner_next[mesh.corner_next], 3: mesh.corner_prev}
        for slot, step in enumerate(range(first, 4 - skip_last)):
            yield slot, None, steps[step]
        return
    size = mesh.face_sizes[mesh.corner_face]
    for slot in range(int(mesh.face_sizes.max()) - first - skip_last):
        source = np.flatnonzero(size > first + skip_last + slot)
        local = (mesh.corner_local[source] + first + slot) % size[source]
        yield slot, source, mesh.face_offsets[mesh.corner_face[source]] + local


def _offset_in_group(mesh: Mesh, block: np.ndarray | int) -> np.ndarray:
    """`(C,)` int64: where corner `c`'s block starts within its vertex's row, blocks `block` long."""
    order = mesh.corners_by_vertex
    start = mesh.vertex_corner_offsets[mesh.face_verts[order]]
    offset = np.empty(mesh.n_corners, dtype=np.int64)
    if np.isscalar(block):
        offset[order] = block * (np.arange(mesh.n_corners) - start)
    else:
        cumulative = np.zeros(mesh.n_corners + 1, dtype=np.int64)
        np.cumsum(block[order], out=cumulative[1:])
        offset[order] = cumulative[:-1] - cumulative[start]
    return offset


def _assemble(mesh: Mesh, masks: StencilMasks) -> sp.csr_array:
    """The `(V + F + E, V)` stencil matrix from the per-edge and per-vertex mask coefficients.

    The CSR arrays are written in place, row by row: vertex rows `[v, smooth-rule blocks of v's corners,
    crease neighbours]`, face rows `[face corners]`, edge rows `[a, b, other corners of each face]`.
    """
    n_v, n_f, n_e, n_c = mesh.n_vertices, mesh.n_faces, mesh.n_edges, mesh.n_corners
    quads = bool((mesh.face_sizes == 4).all())
    size = mesh.face_sizes[mesh.corner_face]
    inv_size = np.full(n_c, 0.25) if quads else 1.0 / size
    end_weight, face_weight, smooth, self_weight, crease_rows, crease_cols, crease_weights = masks
    verts, twin, corner_edge = mesh.face_verts, mesh.corner_twin, mesh.corner_edge

    # Row lengths: a block of `k - 2` entries per smooth corner of a vertex, and per face of an edge.
    all_smooth = bool((smooth > 0.0).all())
    smooth_corner = None if all_smooth else smooth[verts] > 0.0
    block = 2 if quads and all_smooth else np.where(smooth_corner if smooth_corner is not None else True, size - 2, 0)
    if np.isscalar(block):
        smooth_len = block * mesh.vertex_n_faces
    else:
        smooth_len = np.bincount(verts, weights=block, minlength=n_v).astype(np.int64)
    vertex_len = 1 + smooth_len + np.bincount(crease_rows, minlength=n_v)
    all_faces = bool((face_weight != 0.0).all())
    if quads and all_faces:
        edge_block = 2
        edge_len = 2 + 2 * mesh.edge_n_faces
    else:
        edge_block = np.where(face_weight[corner_edge] != 0.0, size - 2, 0)
        edge_len = 2 + np.bincount(corner_edge, weights=edge_block, minlength=n_e).astype(np.int64)
    indptr = np.zeros(n_v + n_f + n_e + 1, dtype=np.int64)
    np.cumsum(np.concatenate([vertex_len, mesh.face_sizes, edge_len]), out=indptr[1:])
    nnz = int(indptr[-1])
    index_dtype = np.int32 if max(nnz, n_v) < 2**31 - 1 else np.int64
    indices = np.empty(nnz, dtype=index_dtype)
    data = np.empty(nnz, dtype=np.float64)

    # Vertex rows: v itself, then per smooth corner its next neighbour and the rest of its face.
    valence = mesh.vertex_valence.astype(np.float64)
    scale = np.where(smooth > 0.0, smooth / np.maximum(valence, 1.0) ** 2, 0.0)
    face_share = 0.25 * mesh.vertex_n_faces if quads else np.bincount(verts, weights=inv_size, minlength=n_v)
    row = indptr[:n_v]
    indices[row] = np.arange(n_v)
    data[row] = smooth * (valence - 2.0) / np.maximum(valence, 1.0) + scale * face_share + self_weight
    if smooth_len.any():
        start = row[verts] + 1 + _offset_in_group(mesh, block)
        corners = slice(None) if all_smooth else np.flatnonzero(smooth_corner)
        at = start[corners]
        weight = scale[verts[corners]]
        indices[at] = verts[mesh.corner_next[corners]]
        data[at] = weight * (1.0 + inv_size[corners] + inv_size[twin[corners]])
        for slot, source, target in _face_corner_slots(mesh, 2, 1):
            if source is None:
                source, target = corners, target[corners]
            elif not all_smooth:
                keep = smooth_corner[source]
                source, target = source[keep], target[keep]
            at = start[source] + 1 + slot
            indices[at] = verts[target]
            data[at] = scale[verts[source]] * inv_size[source]
    if crease_rows.size:
        order = np.argsort(crease_rows, kind="stable")
        first = np.zeros(n_v + 1, dtype=np.int64)
        np.cumsum(np.bincount(crease_rows, minlength=n_v), out=first[1:])
        rank = np.empty(crease_rows.size, dtype=np.int64)
        rank[order] = np.arange(crease_rows.size) - first[crease_rows[order]]
        at = row[crease_rows] + 1 + smooth_len[crease_rows] + rank
        indices[at] = crease_cols
        data[at] = crease_weights

    # Face rows: the corners in order.
    face_start = int(indptr[n_v])
    indices[face_start : face_start + n_c] = verts
    data[face_start : face_start + n_c] = inv_size

    # Edge rows: both ends, then the other corners of the first corner's face, then of its twin's.
    row = indptr[n_v + n_f : n_v + n_f + n_e]
    face_sum = 0.25 * mesh.edge_n_faces if quads else np.bincount(corner_edge, weights=inv_size, minlength=n_e)
    ends = end_weight + face_weight * face_sum
    indices[row] = mesh.edges[:, 0]
    indices[row + 1] = mesh.edges[:, 1]
    data[row] = ends
    data[row + 1] = ends
    if edge_len.max(initial=2) > 2:
        second = (twin >= 0) & (twin < np.arange(n_c))
        if np.isscalar(edge_block):
            start = row[corner_edge] + 2 + edge_block * second
        else:
            start = row[corner_edge] + 2 + np.where(second, edge_block[np.maximum(twin, 0)], 0)
        weight = face_weight[corner_edge] * inv_size
        for slot, source, target in _face_corner_slots(mesh, 2, 0):
            if source is None:
                source = slice(None)
            if not all_faces:
                keep = edge_block[source] > 0
                source = np.flatnonzero(keep) if isinstance(source, slice) else source[keep]
                target = target[keep]
            at = start[source] + slot
            indices[at] = verts[target]
            data[at] = weight[source]

    matrix = sp.csr_array((data, indices, indptr.astype(index_dtype)), shape=(n_v + n_f + n_e, n_v))
    matrix.sum_duplicates()
    return matrix


# ------------------------------------------------------------------------------------------- child mesh


def child_faces(mesh: Mesh) -> Int[np.ndarray, "n_corners 4"]:
    """`(n_corners, 4)` int64: the child quads, one per parent corner (see the module docstring)."""
    faces = np.empty((mesh.n_corners, 4), dtype=np.int64)
    edge_base = mesh.n_vertices + mesh.n_faces
    faces[:, 0] = mesh.face_verts
    np.add(mesh.corner_edge, edge_base, out=faces[:, 1])
    np.add(mesh.corner_face, mesh.n_vertices, out=faces[:, 2])
    faces[:, 3] = faces[mesh.corner_prev, 1]
    return faces


def child_mesh(mesh: Mesh, creases: "_Creases | None" = None) -> Mesh:
    """The refined topology (all quads) with the tags carried over; its relations derive from `mesh`'s."""
    n_child = mesh.n_vertices + mesh.n_faces + mesh.n_edges
    holes = effective_holes(mesh)
    relations = _ChildRelations(mesh)
    if creases is None and (mesh.edge_sharpness.any() or mesh.vertex_sharpness.any()):
        creases = _Creases(mesh)
    edge_sharpness = vertex_sharpness = None
    if creases is not None:
        half_edge_ids, _ = relations.child_edge_ids
        edges = np.zeros(2 * mesh.n_edges + mesh.n_corners)
        edges[half_edge_ids] = creases.child_edge_tags()
        vertices = np.zeros(n_child)
        vertices[: mesh.n_vertices] = decrement_sharpness(mesh.vertex_sharpness)
        edge_sharpness = edges if edges.any() else None
        vertex_sharpness = vertices if vertices.any() else None
    return Mesh.unchecked(
        child_faces(mesh).reshape(-1),
        np.full(mesh.n_corners, 4, dtype=np.int64),
        n_child,
        edge_sharpness=edge_sharpness,
        vertex_sharpness=vertex_sharpness,
        holes=holes[mesh.corner_face] if holes.any() else None,
        boundary=mesh.boundary,
        crease_method=mesh.crease_method,
        triangle_rule=mesh.triangle_rule,
        relations=relations.providers(),
    )


class _ChildRelations:
    """Derives the relations of a refined mesh from its parent's arrays, without sorting.

    Child edges, sorted by `(min, max)` vertex as `Mesh.edges` requires, are first the halves of parent edges
    `(v, edge point of e)` ordered by `(v, e)`, then the edges `(face point of f, edge point of e)` inside
    faces, ordered by `(f, e)`. Holds references to the parent's arrays (not the parent itself); the child
    mesh drops each provider once it has used it.
    """

    _PARENT_ARRAYS = (
        "face_verts",
        "edges",
        "corner_edge",
        "corner_prev",
        "corner_next",
        "corner_twin",
        "corner_face",
        "face_offsets",
        "face_sizes",
        "edge_n_faces",
        "vertex_valence",
        "vertex_n_faces",
        "is_boundary_vertex",
        "corners_by_vertex",
    )

    def __init__(self, mesh: Mesh):
        for name in self._PARENT_ARRAYS:
            setattr(self, name, getattr(mesh, name))
        self.n_vertices, self.n_faces, self.n_edges, self.n_corners = (
            mesh.n_vertices,
            mesh.n_faces,
            mesh.n_edges,
            mesh.n_corners,
        )
        self.n_child = mesh.n_vertices + mesh.n_faces + mesh.n_edges

    @functools.cached_property
    def rank_within_faces(self) -> np.ndarray:
        """`(C,)`: the rank of each corner's outgoing edge id among its face's edge ids (only some relations
        need it, so it is computed on first use)."""
        return _rank_within_faces(self.face_sizes, self.face_offsets, self.corner_edge)

    def providers(self) -> dict:
        """`relation name -> function` for `Mesh.unchecked(relations=...)`."""
        return {
            "edge_keys": lambda: self.edge_keys_and_corner_edge[0],
            "corner_edge": lambda: self.edge_keys_and_corner_edge[1],
            "edge_n_faces": self.edge_n_faces_of_child,
            "corner_twin": self.corner_twin_of_child,
            "vertex_valence": lambda: np.concatenate([self.vertex_valence, self.face_sizes, 2 + self.edge_n_faces]),
            "vertex_n_faces": lambda: np.concatenate([self.vertex_n_faces, self.face_sizes, 2 * self.edge_n_faces]),
            "is_boundary_vertex": lambda: np.concatenate(
                [self.is_boundary_vertex, np.zeros(self.n_faces, dtype=bool), self.edge_n_faces == 1]
            ),
            "corners_by_vertex": self.corners_by_vertex_of_child,
        }

    @functools.cached_property
    def child_edge_ids(self) -> tuple[np.ndarray, np.ndarray]:
        """`(half (E, 2), inner (C,))`: child edge ids of parent edge `e`'s half at end `j`, and of corner
        `c`'s edge (face point, edge point of its outgoing edge)."""
        lo, hi = self.edges[:, 0], self.edges[:, 1]
        edge_ids = np.arange(self.n_edges)
        # Vertex v lists first the edges where it is the larger end, then those where it is the smaller.
        start = offsets_from_counts(self.vertex_valence)
        as_max = np.bincount(hi, minlength=self.n_vertices)
        first_as_min = np.searchsorted(lo, np.arange(self.n_vertices))
        half = np.empty((self.n_edges, 2), dtype=np.int64)
        half[:, 0] = start[lo] + as_max[lo] + (edge_ids - first_as_min[lo])
        by_max = np.argsort(hi, kind="stable")
        max_start = offsets_from_counts(as_max)
        rank = np.empty(self.n_edges, dtype=np.int64)
        rank[by_max] = edge_ids - max_start[hi[by_max]]
        half[:, 1] = start[hi] + rank
        inner = 2 * self.n_edges + self.face_offsets[self.corner_face] + self.rank_within_faces
        return half, inner

    @functools.cached_property
    def edge_keys_and_corner_edge(self) -> tuple[np.ndarray, np.ndarray]:
        half, inner = self.child_edge_ids
        n_child = self.n_child
        edge_point = self.n_vertices + self.n_faces + np.arange(self.n_edges)
        keys = np.empty(2 * self.n_edges + self.n_corners, dtype=np.int64)
        keys[half[:, 0]] = self.edges[:, 0] * n_child + edge_point
        keys[half[:, 1]] = self.edges[:, 1] * n_child + edge_point
        keys[inner] = (self.n_vertices + self.corner_face) * n_child + edge_point[self.corner_edge]
        vertex = self.face_verts  # each child quad starts at the vertex point of its parent corner
        out_edge, in_edge = self.corner_edge, self.corner_edge[self.corner_prev]
        corner_edge = np.empty((self.n_corners, 4), dtype=np.int64)
        corner_edge[:, 0] = half[out_edge, (self.edges[out_edge, 1] == vertex).view(np.int8)]
        corner_edge[:, 1] = inner
        corner_edge[:, 2] = inner[self.corner_prev]
        corner_edge[:, 3] = half[in_edge, (self.edges[in_edge, 1] == vertex).view(np.int8)]
        return keys, corner_edge.reshape(-1)

    def edge_n_faces_of_child(self) -> np.ndarray:
        half, inner = self.child_edge_ids
        counts = np.empty(2 * self.n_edges + self.n_corners, dtype=np.int64)
        counts[half] = self.edge_n_faces[:, None]
        counts[inner] = 2
        return counts

    def corner_twin_of_child(self) -> np.ndarray:
        twin, prev, nxt = self.corner_twin, self.corner_prev, self.corner_next
        out = np.empty((self.n_corners, 4), dtype=np.int64)
        for lo in range(0, self.n_corners, _CHUNK):  # chunks bound the temporaries
            hi = min(lo + _CHUNK, self.n_corners)
            block, t = out[lo:hi], twin[lo:hi]
            boundary = t < 0
            np.multiply(nxt[np.maximum(t, 0)], 4, out=block[:, 0])
            block[:, 0] += 3
            block[boundary, 0] = -1
            np.multiply(nxt[lo:hi], 4, out=block[:, 1])
            block[:, 1] += 2
            np.multiply(prev[lo:hi], 4, out=block[:, 2])
            block[:, 2] += 1
            t = twin[prev[lo:hi]]
            np.multiply(t, 4, out=block[:, 3])
            block[t < 0, 3] = -1
        return out.reshape(-1)

    def corners_by_vertex_of_child(self) -> np.ndarray:
        """Corners grouped by child vertex: vertex points as their parents, face points by corner, edge
        points by the parent edge's corners (the first corner's pair, then its twin's)."""
        corners = np.arange(self.n_corners)
        second = (self.corner_twin >= 0) & (self.corner_twin < corners)
        pair_start = offsets_from_counts(2 * self.edge_n_faces)
        at = pair_start[self.corner_edge] + 2 * second
        out = np.empty(4 * self.n_corners, dtype=np.int64)
        n_part = self.n_corners
        np.multiply(self.corners_by_vertex, 4, out=out[:n_part])
        face_part = out[n_part : 2 * n_part]
        np.multiply(corners, 4, out=face_part)
        face_part += 2
        edge_part = out[2 * n_part :]
        edge_part[at] = 4 * corners + 1
        edge_part[at + 1] = 4 * self.corner_next + 3
        return out


_CHUNK = 1 << 20


def _rank_within_faces(face_sizes, face_offsets, corner_edge) -> np.ndarray:
    """`(C,)` int64: the rank of each corner's outgoing edge id among its face's edge ids."""
    rank = np.empty(len(corner_edge), dtype=np.int64)
    for size in np.unique(face_sizes):
        faces = np.flatnonzero(face_sizes == size)
        corners = face_offsets[faces][:, None] + np.arange(size)
        order = np.argsort(corner_edge[corners], axis=1)
        ranks = np.empty_like(order)
        np.put_along_axis(ranks, order, np.arange(size)[None, :], axis=1)
        rank[corners] = ranks
    return rank
