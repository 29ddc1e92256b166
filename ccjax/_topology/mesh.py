"""Polygon-mesh topology: faces as flat indices + offsets, derived relations, validation.

A `Mesh` holds connectivity and subdivision tags only; vertex positions are a separate `(n_vertices, d)`
array so that they can flow through JAX while topology stays static on the host. Every derived table is
computed once, vectorised with numpy, and cached read-only.

Vocabulary: a *corner* is one entry of a face's vertex list (`n_corners = sum(face_sizes)`); the
half-edge of corner `c` runs from `face_verts[c]` to the next corner's vertex of the same face. Edges are
the unique undirected vertex pairs, sorted by `(min, max)`.
"""

import functools
from collections.abc import Mapping, Sequence

import numpy as np

from .._errors import TopologyError, TopologyErrorCode, list_some

__all__ = ["Mesh", "BOUNDARY_MODES", "CREASE_METHODS", "TRIANGLE_RULES", "INFINITE_SHARPNESS", "effective_holes"]

BOUNDARY_MODES = ("none", "edge_only", "edge_and_corner")
CREASE_METHODS = ("uniform", "chaikin")
TRIANGLE_RULES = ("catmark", "smooth")
INFINITE_SHARPNESS = 10.0


def readonly(array: np.ndarray) -> np.ndarray:
    """`array` as a C-contiguous array that cannot be written to."""
    array = np.ascontiguousarray(array)
    array.setflags(write=False)
    return array


def _offsets_from_counts(counts: np.ndarray) -> np.ndarray:
    offsets = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    return offsets


def expand_ranges(starts: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flattens the integer ranges `[starts[i], starts[i] + counts[i])`.

    **Returns:** `(values, owner)`, both `(sum(counts),)` int64: the range members and the `i` they came from.
    """
    counts = np.asarray(counts, dtype=np.int64)
    owner = np.repeat(np.arange(len(counts)), counts)
    first = _offsets_from_counts(counts)[:-1]
    values = np.arange(owner.size, dtype=np.int64) - np.repeat(first - np.asarray(starts, np.int64), counts)
    return values, owner


class Mesh:
    """Topology of a polygon mesh plus its subdivision tags.

    **Arguments:**

    - `faces`: the faces, each a sequence of `>= 3` vertex indices in counter-clockwise order: a list of
      sequences (any sizes) or an `(n_faces, k)` int array.
    - `n_vertices`: number of vertices (defaults to `max index + 1`); unused vertices are allowed.
    - `edge_sharpness`: crease sharpness, as a mapping `{(a, b): s}`, a pair `(edges (k, 2), sharpness (k,))`,
      or an `(n_edges,)` array in `mesh.edges` order. `s >= 10` is infinitely sharp.
    - `vertex_sharpness`: corner sharpness, as a mapping `{v: s}`, a pair `(vertices (k,), sharpness (k,))`,
      or an `(n_vertices,)` array.
    - `holes`: face indices (or an `(n_faces,)` bool mask) of faces that are holes.
    - `boundary`: boundary interpolation, `"edge_only"` (default), `"edge_and_corner"` or `"none"`.
    - `crease_method`: `"uniform"` (default) or `"chaikin"`.
    - `triangle_rule`: `"catmark"` (default) or `"smooth"`.

    Raises `TopologyError` (a `ValueError`) naming every offending face, edge or vertex for: no faces, a face
    with fewer than 3 vertices, an index out of range, a vertex repeated within a face, an edge shared by more
    than two faces, an edge used twice in the same direction (inconsistent orientation), a vertex whose faces
    form more than one fan, and tags naming non-existent edges, vertices or faces or negative sharpness.
    """

    def __init__(
        self,
        faces,
        n_vertices: int | None = None,
        *,
        edge_sharpness=None,
        vertex_sharpness=None,
        holes=None,
        boundary: str = "edge_only",
        crease_method: str = "uniform",
        triangle_rule: str = "catmark",
    ):
        face_verts, face_sizes = _flatten_faces(faces)
        if n_vertices is None:
            n_vertices = int(face_verts.max()) + 1 if face_verts.size else 0
        self._init_arrays(face_verts, face_sizes, n_vertices, boundary, crease_method, triangle_rule)
        self._validate_topology()
        self._edge_sharpness = readonly(self._normalise_edge_sharpness(edge_sharpness))
        self._vertex_sharpness = readonly(self._normalise_vertex_sharpness(vertex_sharpness))
        self._holes = readonly(self._normalise_holes(holes))

    @classmethod
    def from_arrays(
        cls,
        face_verts: np.ndarray,
        face_sizes: np.ndarray,
        n_vertices: int,
        **tags,
    ) -> "Mesh":
        """Builds a validated mesh from flat `face_verts (n_corners,)` and `face_sizes (n_faces,)`."""
        face_sizes = np.asarray(face_sizes, dtype=np.int64)
        offsets = _offsets_from_counts(face_sizes)
        faces = (np.asarray(face_verts, dtype=np.int64), offsets)
        return cls(_RaggedFaces(*faces), n_vertices, **tags)

    @classmethod
    def _trusted(
        cls,
        face_verts: np.ndarray,
        face_sizes: np.ndarray,
        n_vertices: int,
        *,
        edge_sharpness: np.ndarray | None = None,
        vertex_sharpness: np.ndarray | None = None,
        holes: np.ndarray | None = None,
        boundary: str = "edge_only",
        crease_method: str = "uniform",
        triangle_rule: str = "catmark",
        derived: dict | None = None,
    ) -> "Mesh":
        """Builds a mesh known to be valid (a refinement's child), skipping validation.

        `edge_sharpness`, when given, must be in the order of the edges the mesh derives (or of
        `derived["edges"]` when that is given); `derived` may pre-fill cached tables.
        """
        mesh = cls.__new__(cls)
        mesh._init_arrays(face_verts, face_sizes, n_vertices, boundary, crease_method, triangle_rule)
        for name, value in (derived or {}).items():
            mesh.__dict__[name] = tuple(map(readonly, value)) if isinstance(value, tuple) else readonly(value)
        mesh._edge_sharpness = None if edge_sharpness is None else readonly(edge_sharpness)
        mesh._vertex_sharpness = None if vertex_sharpness is None else readonly(vertex_sharpness)
        mesh._holes = None if holes is None else readonly(holes)
        return mesh

    def _init_arrays(self, face_verts, face_sizes, n_vertices, boundary, crease_method, triangle_rule):
        _check_option("boundary", boundary, BOUNDARY_MODES)
        _check_option("crease_method", crease_method, CREASE_METHODS)
        _check_option("triangle_rule", triangle_rule, TRIANGLE_RULES)
        self.face_verts = readonly(np.asarray(face_verts, dtype=np.int64))
        self.face_sizes = readonly(np.asarray(face_sizes, dtype=np.int64))
        self.n_vertices = int(n_vertices)
        self.boundary = boundary
        self.crease_method = crease_method
        self.triangle_rule = triangle_rule

    # ----------------------------------------------------------------------------------------------- sizes

    @property
    def n_faces(self) -> int:
        return len(self.face_sizes)

    @property
    def n_corners(self) -> int:
        return len(self.face_verts)

    @property
    def n_edges(self) -> int:
        return len(self.edges)

    def __repr__(self) -> str:
        sizes = np.bincount(self.face_sizes)
        kinds = ", ".join(f"{count} {_size_name(size)}" for size, count in enumerate(sizes) if count)
        return f"Mesh(n_vertices={self.n_vertices}, n_faces={self.n_faces} ({kinds}), boundary={self.boundary!r})"

    # ------------------------------------------------------------------------------------------- face tables

    @functools.cached_property
    def face_offsets(self) -> np.ndarray:
        """`(n_faces + 1,)` int64: face `f` owns corners `face_offsets[f]:face_offsets[f + 1]`."""
        return readonly(_offsets_from_counts(self.face_sizes))

    @functools.cached_property
    def corner_face(self) -> np.ndarray:
        """`(n_corners,)` int64: the face of each corner."""
        return readonly(np.repeat(np.arange(self.n_faces), self.face_sizes))

    @functools.cached_property
    def corner_local(self) -> np.ndarray:
        """`(n_corners,)` int64: the position of each corner within its face."""
        return readonly(np.arange(self.n_corners) - self.face_offsets[self.corner_face])

    @functools.cached_property
    def corner_next(self) -> np.ndarray:
        """`(n_corners,)` int64: the next corner of the same face (counter-clockwise)."""
        nxt = np.arange(1, self.n_corners + 1)
        last = self.face_offsets[1:] - 1
        nxt[last] = self.face_offsets[:-1]
        return readonly(nxt)

    @functools.cached_property
    def corner_prev(self) -> np.ndarray:
        """`(n_corners,)` int64: the previous corner of the same face."""
        prv = np.empty(self.n_corners, dtype=np.int64)
        prv[self.corner_next] = np.arange(self.n_corners)
        return readonly(prv)

    def faces_list(self) -> list[list[int]]:
        """The faces as a Python list of vertex lists (for small meshes and interop)."""
        return [part.tolist() for part in np.split(self.face_verts, self.face_offsets[1:-1])]

    def triangles(self) -> np.ndarray:
        """`(n_corners - 2 n_faces, 3)` int64: each face split into a fan of triangles from its first corner."""
        n_tris = self.face_sizes - 2
        tri_face = np.repeat(np.arange(self.n_faces), n_tris)
        local = np.arange(len(tri_face)) - np.repeat(np.cumsum(n_tris) - n_tris, n_tris)
        first = self.face_offsets[tri_face]
        corners = np.stack([first, first + local + 1, first + local + 2], axis=1)
        return self.face_verts[corners]

    # ------------------------------------------------------------------------------------------- edge tables

    @functools.cached_property
    def _edge_keys_and_corner_edge(self) -> tuple[np.ndarray, np.ndarray]:
        a = self.face_verts
        b = self.face_verts[self.corner_next]
        key = np.minimum(a, b) * np.int64(self.n_vertices) + np.maximum(a, b)
        unique_keys, corner_edge = np.unique(key, return_inverse=True)
        return unique_keys, corner_edge.reshape(-1)

    @functools.cached_property
    def edges(self) -> np.ndarray:
        """`(n_edges, 2)` int64: unique undirected edges `(min, max)`, sorted."""
        keys = self._edge_keys_and_corner_edge[0]
        n = np.int64(max(self.n_vertices, 1))
        return readonly(np.stack([keys // n, keys % n], axis=1))

    @functools.cached_property
    def corner_edge(self) -> np.ndarray:
        """`(n_corners,)` int64: the edge of each corner's half-edge (from the corner to the next one)."""
        return readonly(self._edge_keys_and_corner_edge[1])

    @functools.cached_property
    def edge_n_faces(self) -> np.ndarray:
        """`(n_edges,)` int64: number of faces on each edge (1 on the boundary)."""
        return readonly(np.bincount(self.corner_edge, minlength=self.n_edges))

    @functools.cached_property
    def edge_corner_offsets(self) -> np.ndarray:
        """`(n_edges + 1,)` int64: CSR offsets into `edge_corners`."""
        return readonly(_offsets_from_counts(self.edge_n_faces))

    @functools.cached_property
    def edge_corners(self) -> np.ndarray:
        """`(n_corners,)` int64: corners whose half-edge lies on each edge, grouped by edge (CSR)."""
        return readonly(np.argsort(self.corner_edge, kind="stable"))

    @functools.cached_property
    def edge_faces(self) -> np.ndarray:
        """`(n_corners,)` int64: faces on each edge, grouped by edge (CSR with `edge_corner_offsets`)."""
        return readonly(self.corner_face[self.edge_corners])

    @functools.cached_property
    def is_boundary_edge(self) -> np.ndarray:
        """`(n_edges,)` bool: edges with exactly one face."""
        return readonly(self.edge_n_faces == 1)

    @functools.cached_property
    def corner_twin(self) -> np.ndarray:
        """`(n_corners,)` int64: the corner whose half-edge is opposite this one's, or -1 on the boundary."""
        twin = np.full(self.n_corners, -1, dtype=np.int64)
        interior = np.flatnonzero(self.edge_n_faces == 2)
        first = self.edge_corners[self.edge_corner_offsets[interior]]
        second = self.edge_corners[self.edge_corner_offsets[interior] + 1]
        twin[first] = second
        twin[second] = first
        return readonly(twin)

    # ----------------------------------------------------------------------------------------- vertex tables

    @functools.cached_property
    def vertex_valence(self) -> np.ndarray:
        """`(n_vertices,)` int64: number of incident edges."""
        return readonly(np.bincount(self.edges.ravel(), minlength=self.n_vertices))

    @functools.cached_property
    def vertex_n_faces(self) -> np.ndarray:
        """`(n_vertices,)` int64: number of incident faces."""
        return readonly(np.bincount(self.face_verts, minlength=self.n_vertices))

    @functools.cached_property
    def is_boundary_vertex(self) -> np.ndarray:
        """`(n_vertices,)` bool: vertices on a boundary edge."""
        boundary_ends = self.edges[self.is_boundary_edge].ravel()
        return readonly(np.bincount(boundary_ends, minlength=self.n_vertices) > 0)

    @functools.cached_property
    def _vertex_rings(self) -> tuple[np.ndarray, np.ndarray]:
        """Orders each vertex's corners around it; returns `(fan_head, rank)` per corner.

        Rotation around a vertex maps corner `c` to the corner of the same vertex in the face across `c`'s
        outgoing half-edge. A fan is an orbit of that rotation: an open chain starting at a corner whose
        incoming half-edge is on the boundary, or a closed cycle (anchored at its smallest corner).
        """
        twin = self.corner_twin
        prev = self.corner_prev
        n = self.n_corners
        incoming_twin = twin[prev]
        rot_back = np.where(incoming_twin >= 0, incoming_twin, np.arange(n))
        steps = int(np.ceil(np.log2(max(int(self.vertex_n_faces.max(initial=1)), 2)))) + 1
        # Cycles: anchor at the smallest corner of the orbit (pointer-jumping minimum).
        is_head = incoming_twin < 0
        label, ptr = np.arange(n), rot_back.copy()
        for _ in range(steps):
            label = np.minimum(label, label[ptr])
            ptr = ptr[ptr]
        on_cycle = ~is_head[ptr]
        anchors = np.flatnonzero(on_cycle & (label == np.arange(n)))
        back = rot_back.copy()
        back[anchors] = anchors
        # List ranking: distance back to the head of the chain.
        rank = (back != np.arange(n)).astype(np.int64)
        ptr = back
        for _ in range(steps):
            rank = rank + rank[ptr]
            ptr = ptr[ptr]
        return ptr, rank

    @functools.cached_property
    def vertex_corner_offsets(self) -> np.ndarray:
        """`(n_vertices + 1,)` int64: CSR offsets into `vertex_corners`."""
        return readonly(_offsets_from_counts(self.vertex_n_faces))

    @functools.cached_property
    def vertex_corners(self) -> np.ndarray:
        """`(n_corners,)` int64: each vertex's corners in rotation order (CSR with `vertex_corner_offsets`).

        Consecutive corners share an edge: the outgoing half-edge of one is the incoming half-edge of the
        next. A boundary vertex's ring starts at the corner whose incoming edge is on the boundary.
        """
        _, rank = self._vertex_rings
        return readonly(np.lexsort((rank, self.face_verts)))

    @functools.cached_property
    def vertex_faces(self) -> np.ndarray:
        """`(n_corners,)` int64: each vertex's faces in rotation order (CSR with `vertex_corner_offsets`)."""
        return readonly(self.corner_face[self.vertex_corners])

    # ------------------------------------------------------------------------------------------------ charts

    @functools.cached_property
    def ptex_offsets(self) -> np.ndarray:
        """`(n_faces + 1,)` int64: face `f` owns Ptex charts `ptex_offsets[f]:ptex_offsets[f + 1]`."""
        return readonly(_offsets_from_counts(np.where(self.face_sizes == 4, 1, self.face_sizes)))

    def ptex_faces(self) -> tuple[np.ndarray, np.ndarray]:
        """Maps Ptex charts to base faces (OpenSubdiv's `Far::PtexIndices`).

        A quad has one chart with `u` along its first edge (corner 0 to 1) and `v` along its last edge
        (corner 0 to 3). An `n`-gon (`n != 4`) has `n` charts, one per corner `j`, each the quad
        `(corner j, midpoint of edge j, face centre, midpoint of edge j - 1)` after one refinement.

        **Returns:** `(face, corner)`, both `(n_charts,)` int64: the base face of each chart and the corner
        it belongs to (0 for quads).
        """
        counts = np.diff(self.ptex_offsets)
        face = np.repeat(np.arange(self.n_faces), counts)
        corner = np.arange(len(face)) - self.ptex_offsets[face]
        return face, corner

    @property
    def n_ptex_faces(self) -> int:
        return int(self.ptex_offsets[-1])

    # ------------------------------------------------------------------------------------------------- tags

    @property
    def edge_sharpness(self) -> np.ndarray:
        """`(n_edges,)` float64: crease sharpness of each edge in `edges` order (0 = smooth)."""
        if self._edge_sharpness is None:
            self._edge_sharpness = readonly(np.zeros(self.n_edges))
        return self._edge_sharpness

    @property
    def vertex_sharpness(self) -> np.ndarray:
        """`(n_vertices,)` float64: corner sharpness of each vertex (0 = smooth)."""
        if self._vertex_sharpness is None:
            self._vertex_sharpness = readonly(np.zeros(self.n_vertices))
        return self._vertex_sharpness

    @property
    def holes(self) -> np.ndarray:
        """`(n_faces,)` bool: faces tagged as holes."""
        if self._holes is None:
            self._holes = readonly(np.zeros(self.n_faces, dtype=bool))
        return self._holes

    @property
    def has_tags(self) -> bool:
        """Whether any crease, corner or hole is set."""
        return bool(self.edge_sharpness.any() or self.vertex_sharpness.any() or self.holes.any())

    def without_holes(self) -> "Mesh":
        """The faces that produce surface, as a mesh over the same vertices (for export and display).

        Drops the hole faces and, with `boundary="none"`, the faces OpenSubdiv drops at the boundary (refined
        meshes carry both in `holes`). Vertex indices are unchanged (vertices only dropped faces used become
        unused); creases on the surviving edges and corner sharpness are kept. Removing faces can leave
        vertices where two fans meet, so the result is not validated: refine the mesh with its holes.
        """
        holes = effective_holes(self)
        if not holes.any():
            return self
        keep = ~holes
        corners = np.repeat(keep, self.face_sizes)
        mesh = Mesh._trusted(
            self.face_verts[corners],
            self.face_sizes[keep],
            self.n_vertices,
            vertex_sharpness=self.vertex_sharpness,
            boundary=self.boundary,
            crease_method=self.crease_method,
            triangle_rule=self.triangle_rule,
        )
        if self.edge_sharpness.any():
            mesh._edge_sharpness = readonly(self.edge_sharpness[self.edge_index(mesh.edges)])
        return mesh

    def edge_index(self, pairs) -> np.ndarray:
        """`(k,)` int64 indices into `edges` of the vertex pairs `(k, 2)`, or -1 where no such edge exists."""
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        lo, hi = pairs.min(axis=1), pairs.max(axis=1)
        inside = (lo >= 0) & (hi < self.n_vertices)
        keys = np.where(inside, lo, 0) * np.int64(self.n_vertices) + np.where(inside, hi, 0)
        table = self._edge_keys_and_corner_edge[0]
        where = np.clip(np.searchsorted(table, keys), 0, max(len(table) - 1, 0))
        found = inside & (len(table) > 0) & (table[where] == keys)
        return np.where(found, where, -1)

    def with_tags(self, **tags) -> "Mesh":
        """A copy with some tags replaced (same keywords as the constructor); topology is not re-derived."""
        current = dict(
            edge_sharpness=self.edge_sharpness,
            vertex_sharpness=self.vertex_sharpness,
            holes=self.holes,
            boundary=self.boundary,
            crease_method=self.crease_method,
            triangle_rule=self.triangle_rule,
        )
        current.update(tags)
        mesh = Mesh._trusted(
            self.face_verts,
            self.face_sizes,
            self.n_vertices,
            boundary=current["boundary"],
            crease_method=current["crease_method"],
            triangle_rule=current["triangle_rule"],
        )
        mesh.__dict__.update({k: v for k, v in self.__dict__.items() if isinstance(v, np.ndarray | tuple)})
        mesh._edge_sharpness = readonly(mesh._normalise_edge_sharpness(current["edge_sharpness"]))
        mesh._vertex_sharpness = readonly(mesh._normalise_vertex_sharpness(current["vertex_sharpness"]))
        mesh._holes = readonly(mesh._normalise_holes(current["holes"]))
        return mesh

    def _normalise_edge_sharpness(self, value) -> np.ndarray:
        if value is None:
            return np.zeros(self.n_edges)
        if isinstance(value, Mapping):
            value = (list(value.keys()), list(value.values()))
        if isinstance(value, tuple) and len(value) == 2:
            pairs = np.asarray(value[0], dtype=np.int64).reshape(-1, 2)
            sharp = np.broadcast_to(np.asarray(value[1], dtype=np.float64), (len(pairs),))
            index = self.edge_index(pairs)
            missing = np.flatnonzero(index < 0)
            if missing.size:
                raise TopologyError(
                    TopologyErrorCode.BAD_TAG,
                    pairs[missing],
                    f"crease names {missing.size} vertex pair(s) that are not edges of the mesh: "
                    + list_some(pairs[missing]),
                )
            _check_sharpness("edge", pairs, sharp)
            out = np.zeros(self.n_edges)
            np.maximum.at(out, index, sharp)
            return out
        array = np.asarray(value, dtype=np.float64)
        if array.shape != (self.n_edges,):
            raise ValueError(f"edge_sharpness array must have shape (n_edges,) = ({self.n_edges},), got {array.shape}")
        _check_sharpness("edge", self.edges, array)
        return array.copy()

    def _normalise_vertex_sharpness(self, value) -> np.ndarray:
        if value is None:
            return np.zeros(self.n_vertices)
        if isinstance(value, Mapping):
            value = (list(value.keys()), list(value.values()))
        if isinstance(value, tuple) and len(value) == 2:
            verts = np.asarray(value[0], dtype=np.int64).reshape(-1)
            sharp = np.broadcast_to(np.asarray(value[1], dtype=np.float64), verts.shape)
            bad = np.flatnonzero((verts < 0) | (verts >= self.n_vertices))
            if bad.size:
                raise TopologyError(
                    TopologyErrorCode.BAD_TAG,
                    verts[bad],
                    f"corner names vertex indices outside [0, {self.n_vertices}): " + list_some(verts[bad]),
                )
            _check_sharpness("vertex", verts, sharp)
            out = np.zeros(self.n_vertices)
            np.maximum.at(out, verts, sharp)
            return out
        array = np.asarray(value, dtype=np.float64)
        if array.shape != (self.n_vertices,):
            raise ValueError(
                f"vertex_sharpness array must have shape (n_vertices,) = ({self.n_vertices},), got {array.shape}"
            )
        _check_sharpness("vertex", np.arange(self.n_vertices), array)
        return array.copy()

    def _normalise_holes(self, value) -> np.ndarray:
        if value is None:
            return np.zeros(self.n_faces, dtype=bool)
        array = np.asarray(value)
        if array.dtype == bool:
            if array.shape != (self.n_faces,):
                raise ValueError(f"holes mask must have shape (n_faces,) = ({self.n_faces},), got {array.shape}")
            return array.copy()
        faces = array.astype(np.int64).reshape(-1)
        bad = np.flatnonzero((faces < 0) | (faces >= self.n_faces))
        if bad.size:
            raise TopologyError(
                TopologyErrorCode.BAD_TAG,
                faces[bad],
                f"hole names face indices outside [0, {self.n_faces}): " + list_some(faces[bad]),
            )
        mask = np.zeros(self.n_faces, dtype=bool)
        mask[faces] = True
        return mask

    # ----------------------------------------------------------------------------------------- validation

    def _validate_topology(self) -> None:
        if self.n_faces == 0:
            raise TopologyError(TopologyErrorCode.EMPTY_MESH, [], "got 0 faces", "A mesh needs at least one face")
        small = np.flatnonzero(self.face_sizes < 3)
        if small.size:
            raise TopologyError(
                TopologyErrorCode.DEGENERATE_FACE,
                small,
                f"{small.size} face(s) with fewer than 3 vertices: faces " + list_some(small),
            )
        bad = np.flatnonzero((self.face_verts < 0) | (self.face_verts >= self.n_vertices))
        if bad.size:
            faces = self.corner_face[bad]
            detail = ", ".join(
                f"face {f} uses vertex {v}" for f, v in zip(faces[:10].tolist(), self.face_verts[bad][:10].tolist())
            )
            raise TopologyError(
                TopologyErrorCode.INDEX_OUT_OF_RANGE,
                np.stack([faces, self.face_verts[bad]], axis=1),
                f"valid indices are 0..{self.n_vertices - 1}; {detail}" + (" ..." if bad.size > 10 else ""),
            )
        self._check_repeated_vertices()
        self._check_edges()
        self._check_vertex_fans()

    def _check_repeated_vertices(self) -> None:
        order = np.lexsort((self.face_verts, self.corner_face))
        same = (np.diff(self.corner_face[order]) == 0) & (np.diff(self.face_verts[order]) == 0)
        if same.any():
            faces = np.unique(self.corner_face[order][1:][same])
            raise TopologyError(
                TopologyErrorCode.REPEATED_VERTEX,
                faces,
                f"{faces.size} face(s) use a vertex twice: faces " + list_some(faces),
                "Degenerate faces are not supported; remove or split them",
            )

    def _check_edges(self) -> None:
        many = np.flatnonzero(self.edge_n_faces > 2)
        if many.size:
            details = [
                f"edge {tuple(self.edges[e].tolist())} at faces "
                f"{self.edge_faces[self.edge_corner_offsets[e]:self.edge_corner_offsets[e + 1]].tolist()}"
                for e in many[:10]
            ]
            raise TopologyError(
                TopologyErrorCode.NON_MANIFOLD_EDGE,
                self.edges[many],
                f"{many.size} edge(s) with more than two faces: " + "; ".join(details) + (" ..." if many.size > 10 else ""),
                "Non-manifold meshes are not supported",
            )
        interior = np.flatnonzero(self.edge_n_faces == 2)
        first = self.edge_corners[self.edge_corner_offsets[interior]]
        second = self.edge_corners[self.edge_corner_offsets[interior] + 1]
        same_direction = self.face_verts[first] == self.face_verts[second]
        if same_direction.any():
            e = interior[same_direction]
            pairs = [
                f"edge {tuple(self.edges[i].tolist())} in faces {self.corner_face[a]} and {self.corner_face[b]}"
                for i, a, b in zip(e[:10], first[same_direction][:10], second[same_direction][:10])
            ]
            raise TopologyError(
                TopologyErrorCode.INCONSISTENT_ORIENTATION,
                self.edges[e],
                f"{e.size} edge(s) traversed in the same direction by both faces: "
                + "; ".join(pairs)
                + (" ..." if e.size > 10 else ""),
                "Reorient the faces consistently (e.g. trimesh's fix_normals)",
            )

    def _check_vertex_fans(self) -> None:
        head, _ = self._vertex_rings
        pairs = np.unique(np.stack([self.face_verts, head], axis=1), axis=0)
        fans = np.bincount(pairs[:, 0], minlength=self.n_vertices)
        bad = np.flatnonzero(fans > 1)
        if bad.size:
            raise TopologyError(
                TopologyErrorCode.NON_MANIFOLD_VERTEX,
                bad,
                f"{bad.size} vertex/vertices where separate fans of faces meet: vertices "
                + list_some(bad)
                + f" (with {list_some(fans[bad])} fans)",
                "Split such vertices into one copy per fan",
            )


class _RaggedFaces:
    """Faces already flattened as `(face_verts, face_offsets)`."""

    def __init__(self, face_verts: np.ndarray, face_offsets: np.ndarray):
        self.face_verts = face_verts
        self.face_offsets = face_offsets


def _flatten_faces(faces) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(faces, _RaggedFaces):
        return faces.face_verts, np.diff(faces.face_offsets)
    if isinstance(faces, np.ndarray):
        if faces.ndim != 2:
            raise ValueError(f"a faces array must be 2-D (n_faces, k), got shape {faces.shape}")
        if faces.size and not np.issubdtype(faces.dtype, np.integer):
            raise ValueError(f"face indices must be integers, got dtype {faces.dtype}")
        return faces.astype(np.int64).reshape(-1), np.full(len(faces), faces.shape[1], dtype=np.int64)
    if not isinstance(faces, Sequence):
        raise ValueError(f"faces must be a list of vertex lists or an (n_faces, k) int array, got {type(faces)}")
    sizes = np.fromiter((len(face) for face in faces), dtype=np.int64, count=len(faces))
    flat = [v for face in faces for v in face]
    verts = np.asarray(flat)
    if verts.size and not np.issubdtype(verts.dtype, np.integer):
        raise ValueError(f"face indices must be integers, got {verts.dtype}")
    return verts.astype(np.int64), sizes


def _check_option(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


def _check_sharpness(kind: str, elements: np.ndarray, sharpness: np.ndarray) -> None:
    bad = np.flatnonzero(~np.isfinite(sharpness) | (sharpness < 0))
    if bad.size:
        raise TopologyError(
            TopologyErrorCode.BAD_TAG,
            np.asarray(elements)[bad],
            f"{kind} sharpness must be finite and >= 0; got "
            + ", ".join(f"{_plain(e)}: {s}" for e, s in zip(np.asarray(elements)[bad][:10], sharpness[bad][:10])),
        )


def _plain(element):
    element = np.asarray(element)
    return element.item() if element.ndim == 0 else tuple(element.tolist())


def _size_name(size: int) -> str:
    return {3: "tris", 4: "quads"}.get(size, f"{size}-gons")


def effective_holes(mesh: Mesh) -> np.ndarray:
    """`(F,)` bool: the faces that produce no surface, `mesh.holes` plus the faces `boundary="none"` drops.

    With `"none"` (OpenSubdiv's `VTX_BOUNDARY_NONE`), a boundary vertex with an incident boundary edge whose
    sharpness is below infinite (`< 10`) makes every face around it a hole; tagging the boundary edges
    infinitely sharp keeps those faces.
    """
    holes = mesh.holes
    if mesh.boundary != "none" or not mesh.is_boundary_edge.any():
        return holes
    soft = mesh.is_boundary_edge & (mesh.edge_sharpness < INFINITE_SHARPNESS)
    excluding = np.bincount(mesh.edges[soft].reshape(-1), minlength=mesh.n_vertices) > 0
    touches = np.bincount(mesh.corner_face, weights=excluding[mesh.face_verts], minlength=mesh.n_faces) > 0
    return holes | touches
