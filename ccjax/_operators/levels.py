"""One level of Catmull-Clark refinement as a two-stage table, and the table of its transpose (host, numpy).

Forward, from the parent points `P (V, d)`, in OpenSubdiv's order of evaluation:

1. the face points `F (F, d)`, each face's average;
2. the child points `[vertex points (V); F; edge points (E)]` from `P` and `F`: a vertex point reads its
   vertex, (smooth rule) its neighbours and its faces' points, and crease neighbours; an edge point reads
   its two ends and its faces' points.

Reverse mode, from the child cotangent `C = [C_V; C_F; C_E]`:

1. `G (F, d)`, the cotangent of the face points: `C_F[f]` plus what the vertex and edge points around `f`
   took from `F[f]`;
2. the parent cotangent from `C` and `G`: what each child point took from each parent vertex.

Every row is written per kind of row straight into the `(K, rows)` device layout (see `tables`): no sparse
products, no transposes, no sorting. Rows whose weights follow from the topology alone (regular interior
vertices, smooth edges, quads) share one weight pattern, so in regular regions the tables are indices only.
Compared with the plain per-level matrix, reading the face points saves the face-point terms of every edge and
vertex row: 21 entries per vertex instead of 25 on a quad mesh, and as few in reverse mode.
"""

import functools

import numpy as np

from .._refinement.refine import StencilMasks, stencil_masks
from .._topology.mesh import Mesh
from .tables import INDEX_DTYPE, Block, TableLayout, aligned_empty, stage_from_blocks

__all__ = ["level_tables"]


def level_tables(
    mesh: Mesh, masks: StencilMasks | None = None, *, dtype=np.float32, sharp: bool | None = None, **layout
):
    """The forward and transposed tables of one refinement of `mesh` with rules `masks` (default
    `stencil_masks(mesh, sharp=sharp)`; `layout`: the options of `tables.stage_from_blocks`).

    **Returns:** `((layout, arrays), (t_layout, t_arrays), nnz, t_nnz)`: the `(V + F + E, V)` table, the
    `(V, V + F + E)` table of its transpose, and their numbers of stencil entries.
    """
    n_v, n_f, n_e = mesh.n_vertices, mesh.n_faces, mesh.n_edges
    n_child = n_v + n_f + n_e
    rel = _Relations(mesh, stencil_masks(mesh, sharp=sharp) if masks is None else masks)
    del masks
    options = dict(dtype=dtype, **layout)
    # The largest temporaries first (edges), then the two kinds of row that read the packed corners (dropped).
    edge_blocks = rel.edge_point_blocks()
    vertex_blocks, parent_blocks = rel.vertex_point_blocks(), rel.parent_cotangent_blocks()
    rel.__dict__.pop("corner_by_vertex", None)
    face_blocks, g_blocks = rel.face_point_blocks(), rel.face_cotangent_blocks()
    child_blocks = vertex_blocks + [Block.copy_of(_row_range(n_v, n_v + n_f), 1, 0, 2)] + edge_blocks
    del rel, vertex_blocks, edge_blocks  # the relations and masks: only the blocks are needed from here on
    faces, faces_arrays = stage_from_blocks(n_f, face_blocks, 1, **options)
    child, child_arrays = stage_from_blocks(n_child, child_blocks, 2, **options)
    g, g_arrays = stage_from_blocks(n_f, g_blocks, 1, **options)
    parent, parent_arrays = stage_from_blocks(n_v, parent_blocks, 2, **options)
    forward = (TableLayout(n_v, n_child, (faces, child)), faces_arrays + child_arrays)
    transpose = (TableLayout(n_child, n_v, (g, parent)), g_arrays + parent_arrays)
    return forward, transpose, _entries(face_blocks + child_blocks), _entries(g_blocks + parent_blocks)


def _entries(blocks: list[Block]) -> int:
    """Stencil entries (gathered rows, copies and padding not counted)."""
    return sum(sum(block.counts) * len(block.rows) for block in blocks if block.copy is None)


class _Relations:
    """The arrays of one level that the four stages read, computed once.

    `corner_by_vertex (C, 4)` int32 packs, for the corners grouped by vertex, the vertex after and before each
    corner in its face, its face and its edge: a vertex row fetches what it needs about one of its corners in
    one place, and both directions share it.
    """

    def __init__(self, mesh: Mesh, masks: StencilMasks):
        self.mesh, self.masks = mesh, masks
        self.n_v, self.n_f = mesh.n_vertices, mesh.n_faces
        self.edge_base = mesh.n_vertices + mesh.n_faces  # child index of the first edge point
        valence = mesh.vertex_valence.astype(np.float64)
        n = np.maximum(valence, 1.0)
        self.scale = np.where(masks.smooth > 0.0, masks.smooth / n**2, 0.0)  # neighbour and face weight
        self.self_weight = masks.smooth * (valence - 2.0) / n + masks.self_weight
        self.smooth_faces = np.where(masks.smooth > 0.0, mesh.vertex_n_faces, 0).astype(np.int32)
        self.quads = bool((mesh.face_sizes == 4).all())
        self.uniform_end = _constant(masks.end)
        self.uniform_face = _constant(masks.face)
        self.uniform_scale = _constant(self.scale)
        self.uniform_self = _constant(self.self_weight)

    @functools.cached_property
    def corner_by_vertex(self) -> np.ndarray:
        mesh = self.mesh
        packed = np.empty((mesh.n_corners, 4), dtype=np.int32)
        for lo in range(0, mesh.n_corners, _CHUNK):  # chunks bound the temporaries
            corners = mesh.corners_by_vertex[lo : lo + _CHUNK]
            out = packed[lo : lo + _CHUNK]
            if self.quads:  # the corners of face f are 4 f .. 4 f + 3
                base = corners & ~3
                out[:, 0] = mesh.face_verts[base | ((corners + 1) & 3)]
                out[:, 1] = mesh.face_verts[base | ((corners + 3) & 3)]
                np.right_shift(corners, 2, out=out[:, 2], casting="unsafe")
            else:
                out[:, 0] = mesh.face_verts[mesh.corner_next[corners]]
                out[:, 1] = mesh.face_verts[mesh.corner_prev[corners]]
                out[:, 2] = mesh.corner_face[corners]
            out[:, 3] = mesh.corner_edge[corners]
        return packed

    @functools.cached_property
    def corner_face(self) -> np.ndarray:
        mesh = self.mesh
        return np.arange(mesh.n_corners, dtype=np.int32) >> 2 if self.quads else mesh.corner_face

    def vertex_corners(self, rows: np.ndarray, count: int) -> np.ndarray:
        """`(count, r, 4)`: the packed corners of vertices `rows` (each with `count` faces)."""
        starts = self.mesh.vertex_corner_offsets[rows]
        if rows[-1] - rows[0] + 1 == len(rows) and (np.diff(starts) == count).all():  # a contiguous range
            first = int(starts[0])
            grouped = self.corner_by_vertex[first : first + count * len(rows)]
            return grouped.reshape(len(rows), count, 4).transpose(1, 0, 2)
        return self.corner_by_vertex[starts[None] + np.arange(count)[:, None]]

    def _values(self, uniform, values, at):
        return uniform if uniform is not None else _take(values, at) if at.ndim == 1 else values[at]

    # ------------------------------------------------------------------------------------------ forward

    def face_point_blocks(self) -> list[Block]:
        mesh = self.mesh
        blocks = []
        for size, rows in _kinds(mesh.face_sizes):
            if self.quads:
                cols = aligned_empty((4, mesh.n_faces), INDEX_DTYPE)
                cols[:] = mesh.face_verts.reshape(-1, 4).T
            else:
                cols = _slots(mesh.face_verts, mesh.face_offsets[rows], size, INDEX_DTYPE)
            blocks.append(Block(rows, (size,), cols, [(size, 1.0 / size)]))
        return blocks

    def vertex_point_blocks(self) -> list[Block]:
        masks = self.masks
        crease_count = np.bincount(masks.crease_rows, minlength=self.n_v)
        crease_slot = _rank_in_rows(masks.crease_rows, self.n_v)
        kinds = self.smooth_faces * (int(crease_count.max(initial=0)) + 1) + crease_count
        blocks = []
        for _, rows in _kinds(kinds):
            nf, nc = int(self.smooth_faces[rows[0]]), int(crease_count[rows[0]])
            cols = aligned_empty((1 + nf + nc + nf, len(rows)), INDEX_DTYPE)
            cols[0] = rows
            scale = self._values(self.uniform_scale, self.scale, rows)
            weights = [(1, self._values(self.uniform_self, self.self_weight, rows))]
            if nf:
                corners = self.vertex_corners(rows, nf)
                cols[1 : 1 + nf] = corners[..., 0]
                cols[1 + nf + nc :] = corners[..., 2]
                weights.append((nf, scale))
            if nc:
                cols[1 + nf : 1 + nf + nc], crease_weights = _crease_slots(
                    masks.crease_rows, masks.crease_cols, masks.crease_weights, crease_slot, rows, nc, self.n_v
                )
                weights.append((nc, crease_weights))
            if nf:
                weights.append((nf, scale))
            blocks.append(Block(rows, (1 + nf + nc, nf), cols, weights))
        return blocks

    def edge_point_blocks(self) -> list[Block]:
        mesh, masks = self.mesh, self.masks
        with_faces = mesh.edge_n_faces.astype(np.int8)
        with_faces[masks.face == 0.0] = 0
        kinds = list(_kinds(with_faces))
        if len(kinds) == 1 and kinds[0][0] == 2:  # every edge reads two faces: fill the table in place
            faces = aligned_empty((4, mesh.n_edges), INDEX_DTYPE)
            _edge_faces(mesh, self.corner_face, out=faces[2:])
        else:
            faces = _edge_faces(mesh, self.corner_face)
        blocks = []
        for nf, edges in kinds:
            cols = faces if faces.dtype == INDEX_DTYPE else aligned_empty((2 + nf, len(edges)), INDEX_DTYPE)
            cols[:2] = _take(mesh.edges, edges).T
            weights = [(2, self._values(self.uniform_end, masks.end, edges))]
            if nf:
                if cols is not faces:
                    cols[2:] = faces[:nf, edges]
                weights.append((nf, self._values(self.uniform_face, masks.face, edges)))
            blocks.append(Block((self.edge_base + edges).astype(np.int32), (2, nf), cols, weights))
        return blocks

    # ------------------------------------------------------------------------------------------ reverse

    def face_cotangent_blocks(self) -> list[Block]:
        """`G[f] = C_F[f] + sum over f's corners c of scale(v_c) C_V[v_c] + face(e_c) C_E[e_c]`."""
        mesh, masks = self.mesh, self.masks
        blocks = []
        for size, rows in _kinds(mesh.face_sizes):
            if self.quads:
                verts = mesh.face_verts.reshape(-1, 4).T
                edges = mesh.corner_edge.reshape(-1, 4).T
            else:
                corners = mesh.face_offsets[rows][None] + np.arange(size)[:, None]
                verts, edges = mesh.face_verts[corners], mesh.corner_edge[corners]
            cols = aligned_empty((1 + 2 * size, len(rows)), INDEX_DTYPE)
            cols[0] = self.n_v + rows
            cols[1 : 1 + size] = verts
            cols[1 + size :] = edges
            cols[1 + size :] += self.edge_base
            weights = [(1, 1.0), (size, self._values(self.uniform_scale, self.scale, verts)),
                       (size, self._values(self.uniform_face, masks.face, edges))]
            blocks.append(Block(rows, (1 + 2 * size,), cols, weights))
        return blocks

    def parent_cotangent_blocks(self) -> list[Block]:
        """Row `p`: `C_V[p]`, `C_V` of the neighbours whose smooth rule reads `p`, `C_E` of `p`'s edges and the
        crease neighbours that read `p` (`C` slots), then `G` of `p`'s faces (`G` slots)."""
        mesh, masks = self.mesh, self.masks
        n_v = self.n_v
        # Extra C slots: the incoming boundary edge of each boundary corner, and the transposed crease entries.
        prev = mesh.corner_prev if self.extra_needed else None
        boundary_corner = np.flatnonzero(mesh.corner_twin[prev] < 0) if prev is not None else np.zeros(0, int)
        in_edge = mesh.corner_edge[prev[boundary_corner]] if prev is not None else np.zeros(0, int)
        extra_rows = np.concatenate([mesh.face_verts[boundary_corner], masks.crease_cols])
        extra_cols = np.concatenate([self.edge_base + in_edge, masks.crease_rows])
        extra_weights = np.concatenate([masks.end[in_edge], masks.crease_weights])
        extra_count = np.bincount(extra_rows, minlength=n_v)
        extra_slot = _rank_in_rows(extra_rows, n_v)
        n_faces = mesh.vertex_n_faces
        kinds = n_faces * (int(extra_count.max(initial=0)) + 1) + extra_count
        inv_size = None if self.quads else 1.0 / mesh.face_sizes
        blocks = []
        for _, rows in _kinds(kinds):
            nf, nx = int(n_faces[rows[0]]), int(extra_count[rows[0]])
            width = 1 + 2 * nf + nx
            cols = aligned_empty((width + nf, len(rows)), INDEX_DTYPE)
            cols[0] = rows
            weights = [(1, self._values(self.uniform_self, self.self_weight, rows))]
            if nf:
                corners = self.vertex_corners(rows, nf)
                neighbours, edges, faces = corners[..., 1], corners[..., 3], corners[..., 2]
                cols[1 : 1 + nf] = neighbours
                cols[1 + nf : 1 + 2 * nf] = edges
                cols[1 + nf : 1 + 2 * nf] += self.edge_base
                cols[width:] = faces
                weights += [(nf, self._values(self.uniform_scale, self.scale, neighbours)),
                            (nf, self._values(self.uniform_end, masks.end, edges))]
            if nx:
                cols[1 + 2 * nf : width], extra_w = _crease_slots(
                    extra_rows, extra_cols, extra_weights, extra_slot, rows, nx, n_v
                )
                weights.append((nx, extra_w))
            if nf:
                weights.append((nf, 0.25 if inv_size is None else inv_size[faces]))
            blocks.append(Block(rows, (width, nf), cols, weights))
        return blocks

    @property
    def extra_needed(self) -> bool:
        """Whether any vertex has an incoming boundary edge (else no corner_prev / corner_twin lookups)."""
        return bool((self.mesh.edge_n_faces == 1).any())


# ------------------------------------------------------------------------------------------------ helpers


def _kinds(keys: np.ndarray):
    """`(key, rows)` for each distinct small non-negative `keys` value, rows increasing."""
    if keys.size and keys[0] == keys[-1] and (keys == keys[0]).all():
        yield int(keys[0]), _row_range(0, len(keys))
        return
    for key in np.flatnonzero(np.bincount(keys)):
        yield int(key), np.flatnonzero(keys == key).astype(np.int32)


def _take(values: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """`values[rows]`, a view when `rows` is every row in order."""
    if len(rows) == len(values) and (len(rows) == 0 or (rows[0] == 0 and rows[-1] == len(rows) - 1)):
        return values  # rows are increasing and unique: all of them
    return values[rows]


def _row_range(start: int, stop: int) -> np.ndarray:
    """`start:stop` as int32 row ids (levels never reach 2**31 rows: see `check_levels`)."""
    return np.arange(start, stop, dtype=np.int32)


def _slots(values: np.ndarray, starts: np.ndarray, width: int, dtype=None) -> np.ndarray:
    """`(width, r)`: `values[starts[i] + k]` at `[k, i]`."""
    out = np.empty((width, len(starts)), dtype=values.dtype) if dtype is None else aligned_empty(
        (width, len(starts)), dtype)
    for k in range(width):
        out[k] = values[starts + k]
    return out


def _constant(values: np.ndarray):
    """The value of an array whose entries are all equal (None if they are not, or it is empty)."""
    if values.size and values.flat[0] == values.flat[-1] and (values == values.flat[0]).all():
        return float(values.flat[0])
    return None


def _rank_in_rows(rows: np.ndarray, n: int) -> np.ndarray:
    """The rank of each entry among the entries of its row (in the given order)."""
    if rows.size == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(rows, kind="stable")
    first = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=n), out=first[1:])
    rank = np.empty(rows.size, dtype=np.int64)
    rank[order] = np.arange(rows.size) - first[rows[order]]
    return rank


def _crease_slots(entry_rows, entry_cols, entry_weights, entry_slot, rows, count, n):
    """Columns `(count, r)` and weights `(count, r)` of the entries `(entry_rows, ...)` of `rows`."""
    where = np.full(n, -1, dtype=np.int64)
    where[rows] = np.arange(len(rows))
    mine = np.flatnonzero(where[entry_rows] >= 0)
    cols = np.empty((count, len(rows)), dtype=INDEX_DTYPE)
    weights = np.empty((count, len(rows)))
    cols[entry_slot[mine], where[entry_rows[mine]]] = entry_cols[mine]
    weights[entry_slot[mine], where[entry_rows[mine]]] = entry_weights[mine]
    return cols, weights


def _edge_faces(mesh: Mesh, corner_face: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """`(2, E)`: the faces of each edge (the second is -1, or left as it is in `out`, on the boundary)."""
    if out is None:
        out = np.full((2, mesh.n_edges), -1, dtype=np.int32)
    for lo in range(0, mesh.n_corners, _CHUNK):  # chunks bound the temporaries
        twin = mesh.corner_twin[lo : lo + _CHUNK]
        first = twin > np.arange(lo, lo + len(twin))  # the smaller corner of an interior edge ...
        first |= twin < 0  # ... or the only one of a boundary edge
        edge, face = mesh.corner_edge[lo : lo + _CHUNK], corner_face[lo : lo + _CHUNK]
        out[0, edge[first]] = face[first]
        np.logical_not(first, out=first)
        out[1, edge[first]] = face[first]
    return out


_CHUNK = 1 << 20
