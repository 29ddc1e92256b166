"""Polygon-mesh topology as a frozen value: faces as flat indices + sizes, tags, derived relations.

A `Mesh` holds connectivity and subdivision tags only; vertex positions are a separate `(n_vertices, d)`
array so that they can flow through JAX while topology stays on the host. A mesh never changes: its arrays
are read-only, every derived relation is computed once (vectorised numpy) and cached read-only, and two meshes
are equal (and hash equal) when their faces, vertex count, tags and options are, whatever objects they are.

Vocabulary: a *corner* is one entry of a face's vertex list (`n_corners = sum(face_sizes)`); the half-edge of
corner `c` runs from `face_verts[c]` to the next corner's vertex of the same face. Edges are the unique
undirected vertex pairs, sorted by `(min, max)`. Relations are named `<from>_<to>` (`corner_edge`,
`vertex_corners`, ...), CSR tables come with `*_offsets`.

Construction: `Mesh(faces, ...)` validates (`validate.py`) and normalises tags (`tags.py`).
`Mesh.unchecked(...)` builds a mesh from arrays known to be valid, such as a refinement's child, and may be
given some derived relations as functions of the parent (`relations=`), computed on first use.
"""

import functools
import hashlib
from collections.abc import Callable, Mapping

import numpy as np
from jaxtyping import Bool, Float, Int

from .._errors import TopologyErrorCode
from .tags import (
    BOUNDARY_MODES,
    CREASE_METHODS,
    INFINITE_SHARPNESS,
    TRIANGLE_RULES,
    check_option,
    edge_sharpness,
    hole_mask,
    index_array,
    vertex_sharpness,
)
from .validate import check_topology, flat_faces, vertex_count

__all__ = ["DERIVABLE_RELATIONS", "Mesh", "effective_holes", "offsets_from_counts", "readonly"]

DERIVABLE_RELATIONS = (
    "edge_keys",
    "corner_edge",
    "edge_n_faces",
    "corner_twin",
    "vertex_valence",
    "vertex_n_faces",
    "is_boundary_vertex",
    "corners_by_vertex",
)
"""Relations that `Mesh.unchecked(..., relations=...)` accepts ready-made (as arrays or functions)."""


def readonly(array) -> np.ndarray:
    """`array` as a C-contiguous numpy array that cannot be written to."""
    array = np.ascontiguousarray(array)
    array.setflags(write=False)
    return array


def offsets_from_counts(counts: Int[np.ndarray, " n"]) -> Int[np.ndarray, " n_plus_1"]:
    """CSR offsets `(n + 1,)` int64 from row counts `(n,)`."""
    offsets = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    return offsets


class Mesh:
    """Topology of a polygon mesh plus its subdivision tags (a frozen, hashable value).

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
    form more than one fan, and tags naming non-existent edges, vertices or faces or negative sharpness. Raises
    `InputError` (a `ValueError`) for arguments of the wrong kind (faces that are not sequences of indices, a
    vertex count that is not an integer, an unknown option).

    **Attributes:** `face_verts (n_corners,)`, `face_sizes (n_faces,)`, `n_vertices`, the tags
    `edge_sharpness (n_edges,)`, `vertex_sharpness (n_vertices,)`, `holes (n_faces,)`, the options `boundary`,
    `crease_method`, `triangle_rule`, and the derived relations below (all read-only numpy arrays).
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
        face_verts, face_sizes = flat_faces(faces)
        tags = dict(edge_sharpness=edge_sharpness, vertex_sharpness=vertex_sharpness, holes=holes, boundary=boundary,
                    crease_method=crease_method, triangle_rule=triangle_rule)
        self._construct(face_verts, face_sizes, n_vertices, tags)

    def _construct(self, face_verts, face_sizes, n_vertices, tags: dict) -> None:
        unknown = set(tags) - {"edge_sharpness", "vertex_sharpness", "holes", "boundary", "crease_method",
                               "triangle_rule"}
        if unknown:
            raise TypeError(f"unexpected tag keywords {sorted(unknown)}")
        n_vertices = vertex_count(face_verts, len(face_verts), n_vertices)
        options = [tags.get("boundary", "edge_only"), tags.get("crease_method", "uniform"),
                   tags.get("triangle_rule", "catmark")]
        self._set_arrays(face_verts, face_sizes, n_vertices, *options, None)
        check_topology(self)
        self._set_tags(tags.get("edge_sharpness"), tags.get("vertex_sharpness"), tags.get("holes"))

    @classmethod
    def from_flat(
        cls,
        face_verts: Int[np.ndarray, " n_corners"],
        face_sizes: Int[np.ndarray, " n_faces"],
        n_vertices: int | None = None,
        **tags,
    ) -> "Mesh":
        """A validated mesh from flat `face_verts (n_corners,)` and `face_sizes (n_faces,)` (face `f` is the next
        `face_sizes[f]` entries), without building a Python list per face; `tags` as for the constructor."""
        face_verts = index_array(face_verts, "face vertex indices", code=TopologyErrorCode.INDEX_OUT_OF_RANGE)
        face_sizes = index_array(face_sizes, "face sizes", code=TopologyErrorCode.DEGENERATE_FACE).reshape(-1)
        if face_sizes.size and (face_sizes.min() < 0 or face_sizes.sum() != face_verts.size):
            raise ValueError(
                f"face_sizes must be non-negative and sum to len(face_verts) = {face_verts.size}, "
                f"got sizes summing to {int(face_sizes.sum())}"
            )
        mesh = cls.__new__(cls)
        mesh._construct(face_verts.reshape(-1), face_sizes, n_vertices, tags)
        return mesh

    @classmethod
    def unchecked(
        cls,
        face_verts: Int[np.ndarray, " n_corners"],
        face_sizes: Int[np.ndarray, " n_faces"],
        n_vertices: int,
        *,
        edge_sharpness: Float[np.ndarray, " n_edges"] | None = None,
        vertex_sharpness: Float[np.ndarray, " n_vertices"] | None = None,
        holes: Bool[np.ndarray, " n_faces"] | None = None,
        boundary: str = "edge_only",
        crease_method: str = "uniform",
        triangle_rule: str = "catmark",
        relations: Mapping[str, "np.ndarray | Callable[[], np.ndarray]"] | None = None,
    ) -> "Mesh":
        """A mesh from flat arrays known to be valid (a refinement's child, a subset of a valid mesh's faces),
        without the topology checks.

        Tags are dense arrays in the mesh's own order (`edge_sharpness` in the order of the edges it derives;
        `None` for all zero). `relations` may supply any of `DERIVABLE_RELATIONS`, each an array or a function
        called once on first use (e.g. derived from a parent mesh without sorting); they are trusted.
        """
        unknown = set(relations or ()) - set(DERIVABLE_RELATIONS)
        if unknown:
            raise ValueError(f"relations must be among {DERIVABLE_RELATIONS}, got {sorted(unknown)}")
        mesh = cls.__new__(cls)
        mesh._set_arrays(face_verts, face_sizes, n_vertices, boundary, crease_method, triangle_rule, relations)
        for name, value in (("_edge_sharpness", edge_sharpness), ("_vertex_sharpness", vertex_sharpness),
                            ("_holes", holes)):
            object.__setattr__(mesh, name, None if value is None else readonly(value))
        return mesh

    def _set_arrays(self, face_verts, face_sizes, n_vertices, boundary, crease_method, triangle_rule, relations):
        set_ = functools.partial(object.__setattr__, self)
        set_("boundary", check_option("boundary", boundary, BOUNDARY_MODES))
        set_("crease_method", check_option("crease_method", crease_method, CREASE_METHODS))
        set_("triangle_rule", check_option("triangle_rule", triangle_rule, TRIANGLE_RULES))
        set_("face_verts", readonly(np.asarray(face_verts, dtype=np.int64)))
        set_("face_sizes", readonly(np.asarray(face_sizes, dtype=np.int64)))
        set_("n_vertices", int(n_vertices))
        set_("_relations", dict(relations or {}))

    def _set_tags(self, edges, vertices, holes):
        set_ = functools.partial(object.__setattr__, self)
        set_("_edge_sharpness", None if edges is None else readonly(
            edge_sharpness(edges, self.n_edges, self.edge_index, self.edges)))
        set_("_vertex_sharpness", None if vertices is None else readonly(vertex_sharpness(vertices, self.n_vertices)))
        set_("_holes", None if holes is None else readonly(hole_mask(holes, self.n_faces)))

    def _derive(self, name: str, compute: Callable[[], np.ndarray]) -> np.ndarray:
        """A derivable relation: the one supplied at construction if any (then forgotten), else `compute()`."""
        supplied = self._relations.pop(name, None)
        value = compute() if supplied is None else (supplied() if callable(supplied) else supplied)
        return readonly(value)

    def __setattr__(self, name, value):
        raise AttributeError(f"Mesh is immutable: cannot set {name!r} (use with_tags() for other tags)")

    def __delattr__(self, name):
        raise AttributeError(f"Mesh is immutable: cannot delete {name!r}")

    # ---------------------------------------------------------------------------------------- value semantics

    @functools.cached_property
    def digest(self) -> str:
        """A hex digest of the faces, vertex count, tags and options: equal meshes have equal digests."""
        h = hashlib.blake2b(digest_size=20)
        h.update(f"{self.n_vertices}|{self.boundary}|{self.crease_method}|{self.triangle_rule}|".encode())
        for array in (self.face_sizes, self.face_verts, self.edge_sharpness, self.vertex_sharpness, self.holes):
            h.update(np.int64(array.size).tobytes())
            h.update(np.ascontiguousarray(array).tobytes())
        return h.hexdigest()

    def __eq__(self, other) -> bool:
        if not isinstance(other, Mesh):
            return NotImplemented
        return self is other or self.digest == other.digest

    def __hash__(self) -> int:
        return hash(self.digest)

    # ----------------------------------------------------------------------------------------------- sizes

    @property
    def n_faces(self) -> int:
        return len(self.face_sizes)

    @property
    def n_corners(self) -> int:
        return len(self.face_verts)

    @property
    def n_edges(self) -> int:
        return len(self.edge_keys)

    def __repr__(self) -> str:
        sizes = np.bincount(self.face_sizes)
        kinds = ", ".join(f"{count} {_size_name(size)}" for size, count in enumerate(sizes) if count)
        return f"Mesh(n_vertices={self.n_vertices}, n_faces={self.n_faces} ({kinds}), boundary={self.boundary!r})"

    # ------------------------------------------------------------------------------------------- face tables

    @functools.cached_property
    def face_offsets(self) -> Int[np.ndarray, " n_faces_plus_1"]:
        """`(n_faces + 1,)` int64: face `f` owns corners `face_offsets[f]:face_offsets[f + 1]`."""
        return readonly(offsets_from_counts(self.face_sizes))

    @functools.cached_property
    def corner_face(self) -> Int[np.ndarray, " n_corners"]:
        """`(n_corners,)` int64: the face of each corner."""
        return readonly(np.repeat(np.arange(self.n_faces), self.face_sizes))

    @functools.cached_property
    def corner_local(self) -> Int[np.ndarray, " n_corners"]:
        """`(n_corners,)` int64: the position of each corner within its face."""
        return readonly(np.arange(self.n_corners) - self.face_offsets[self.corner_face])

    @functools.cached_property
    def corner_next(self) -> Int[np.ndarray, " n_corners"]:
        """`(n_corners,)` int64: the next corner of the same face (counter-clockwise)."""
        nxt = np.arange(1, self.n_corners + 1)
        last = self.face_offsets[1:] - 1
        nxt[last] = self.face_offsets[:-1]
        return readonly(nxt)

    @functools.cached_property
    def corner_prev(self) -> Int[np.ndarray, " n_corners"]:
        """`(n_corners,)` int64: the previous corner of the same face."""
        prv = np.empty(self.n_corners, dtype=np.int64)
        prv[self.corner_next] = np.arange(self.n_corners)
        return readonly(prv)

    def faces_list(self) -> list[list[int]]:
        """The faces as a Python list of vertex lists (for small meshes and interop)."""
        return [part.tolist() for part in np.split(self.face_verts, self.face_offsets[1:-1])]

    def triangles(self) -> Int[np.ndarray, "n_triangles 3"]:
        """`(n_corners - 2 n_faces, 3)` int64: each face split into a fan of triangles from its first corner."""
        n_tris = self.face_sizes - 2
        tri_face = np.repeat(np.arange(self.n_faces), n_tris)
        local = np.arange(len(tri_face)) - np.repeat(np.cumsum(n_tris) - n_tris, n_tris)
        first = self.face_offsets[tri_face]
        corners = np.stack([first, first + local + 1, first + local + 2], axis=1)
        return self.face_verts[corners]

    # ------------------------------------------------------------------------------------------- edge tables

    @functools.cached_property
    def edge_keys(self) -> Int[np.ndarray, " n_edges"]:
        """`(n_edges,)` int64, sorted: `min * n_vertices + max` of each edge (the key `edge_index` searches)."""
        return self._derive("edge_keys", lambda: self._unique_edges[0])

    @functools.cached_property
    def corner_edge(self) -> Int[np.ndarray, " n_corners"]:
        """`(n_corners,)` int64: the edge of each corner's half-edge (from the corner to the next one)."""
        return self._derive("corner_edge", lambda: self._unique_edges[1])

    @functools.cached_property
    def _unique_edges(self) -> tuple[np.ndarray, np.ndarray]:
        a = self.face_verts
        b = self.face_verts[self.corner_next]
        key = np.minimum(a, b) * np.int64(self.n_vertices) + np.maximum(a, b)
        unique_keys, corner_edge = np.unique(key, return_inverse=True)
        return unique_keys, corner_edge.reshape(-1)

    @functools.cached_property
    def edges(self) -> Int[np.ndarray, "n_edges 2"]:
        """`(n_edges, 2)` int64: unique undirected edges `(min, max)`, sorted."""
        keys = self.edge_keys
        n = np.int64(max(self.n_vertices, 1))
        return readonly(np.stack([keys // n, keys % n], axis=1))

    @functools.cached_property
    def edge_n_faces(self) -> Int[np.ndarray, " n_edges"]:
        """`(n_edges,)` int64: number of faces on each edge (1 on the boundary)."""
        return self._derive("edge_n_faces", lambda: np.bincount(self.corner_edge, minlength=self.n_edges))

    @functools.cached_property
    def edge_corner_offsets(self) -> np.ndarray:
        """`(n_edges + 1,)` int64: CSR offsets into `edge_corners`."""
        return readonly(offsets_from_counts(self.edge_n_faces))

    @functools.cached_property
    def edge_corners(self) -> np.ndarray:
        """`(n_corners,)` int64: corners whose half-edge lies on each edge, grouped by edge (CSR)."""
        return readonly(np.argsort(self.corner_edge, kind="stable"))

    @functools.cached_property
    def edge_faces(self) -> np.ndarray:
        """`(n_corners,)` int64: faces on each edge, grouped by edge (CSR with `edge_corner_offsets`)."""
        return readonly(self.corner_face[self.edge_corners])

    @functools.cached_property
    def is_boundary_edge(self) -> Bool[np.ndarray, " n_edges"]:
        """`(n_edges,)` bool: edges with exactly one face."""
        return readonly(self.edge_n_faces == 1)

    @functools.cached_property
    def corner_twin(self) -> Int[np.ndarray, " n_corners"]:
        """`(n_corners,)` int64: the corner whose half-edge is opposite this one's, or -1 on the boundary."""
        return self._derive("corner_twin", self._compute_corner_twin)

    def _compute_corner_twin(self) -> np.ndarray:
        twin = np.full(self.n_corners, -1, dtype=np.int64)
        interior = np.flatnonzero(self.edge_n_faces == 2)
        first = self.edge_corners[self.edge_corner_offsets[interior]]
        second = self.edge_corners[self.edge_corner_offsets[interior] + 1]
        twin[first] = second
        twin[second] = first
        return twin

    # ----------------------------------------------------------------------------------------- vertex tables

    @functools.cached_property
    def vertex_valence(self) -> Int[np.ndarray, " n_vertices"]:
        """`(n_vertices,)` int64: number of incident edges."""
        return self._derive("vertex_valence", lambda: np.bincount(self.edges.ravel(), minlength=self.n_vertices))

    @functools.cached_property
    def vertex_n_faces(self) -> Int[np.ndarray, " n_vertices"]:
        """`(n_vertices,)` int64: number of incident faces."""
        return self._derive("vertex_n_faces", lambda: np.bincount(self.face_verts, minlength=self.n_vertices))

    @functools.cached_property
    def is_boundary_vertex(self) -> Bool[np.ndarray, " n_vertices"]:
        """`(n_vertices,)` bool: vertices on a boundary edge."""
        return self._derive(
            "is_boundary_vertex",
            lambda: np.bincount(self.edges[self.is_boundary_edge].ravel(), minlength=self.n_vertices) > 0,
        )

    @functools.cached_property
    def corners_by_vertex(self) -> Int[np.ndarray, " n_corners"]:
        """`(n_corners,)` int64: the corners grouped by vertex (CSR with `vertex_corner_offsets`), in any
        order within a vertex (cheaper than the rotation order of `vertex_corners`)."""
        return self._derive("corners_by_vertex", lambda: np.argsort(self.face_verts, kind="stable"))

    @functools.cached_property
    def vertex_n_fans(self) -> Int[np.ndarray, " n_vertices"]:
        """`(n_vertices,)` int64: the number of fans of faces at each vertex (1 on a manifold; 0 if unused)."""
        head, _ = self._vertex_rings
        pairs = np.unique(np.stack([self.face_verts, head], axis=1), axis=0)
        return readonly(np.bincount(pairs[:, 0], minlength=self.n_vertices))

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
        return readonly(offsets_from_counts(self.vertex_n_faces))

    @functools.cached_property
    def vertex_corners(self) -> Int[np.ndarray, " n_corners"]:
        """`(n_corners,)` int64: each vertex's corners in rotation order (CSR with `vertex_corner_offsets`).

        Consecutive corners share an edge: the outgoing half-edge of one is the incoming half-edge of the
        next. A boundary vertex's ring starts at the corner whose incoming edge is on the boundary.
        """
        _, rank = self._vertex_rings
        return readonly(np.lexsort((rank, self.face_verts)))

    @functools.cached_property
    def vertex_faces(self) -> Int[np.ndarray, " n_corners"]:
        """`(n_corners,)` int64: each vertex's faces in rotation order (CSR with `vertex_corner_offsets`)."""
        return readonly(self.corner_face[self.vertex_corners])

    # ------------------------------------------------------------------------------------------------ charts

    @functools.cached_property
    def ptex_offsets(self) -> Int[np.ndarray, " n_faces_plus_1"]:
        """`(n_faces + 1,)` int64: face `f` owns Ptex charts `ptex_offsets[f]:ptex_offsets[f + 1]`."""
        return readonly(offsets_from_counts(np.where(self.face_sizes == 4, 1, self.face_sizes)))

    def ptex_faces(self) -> tuple[Int[np.ndarray, " n_charts"], Int[np.ndarray, " n_charts"]]:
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

    @functools.cached_property
    def edge_sharpness(self) -> Float[np.ndarray, " n_edges"]:
        """`(n_edges,)` float64: crease sharpness of each edge in `edges` order (0 = smooth)."""
        return self._edge_sharpness if self._edge_sharpness is not None else readonly(np.zeros(self.n_edges))

    @functools.cached_property
    def vertex_sharpness(self) -> Float[np.ndarray, " n_vertices"]:
        """`(n_vertices,)` float64: corner sharpness of each vertex (0 = smooth)."""
        return self._vertex_sharpness if self._vertex_sharpness is not None else readonly(np.zeros(self.n_vertices))

    @functools.cached_property
    def holes(self) -> Bool[np.ndarray, " n_faces"]:
        """`(n_faces,)` bool: faces tagged as holes."""
        return self._holes if self._holes is not None else readonly(np.zeros(self.n_faces, dtype=bool))

    @property
    def has_tags(self) -> bool:
        """Whether any crease, corner or hole is set."""
        return bool(self.edge_sharpness.any() or self.vertex_sharpness.any() or self.holes.any())

    def edge_index(self, pairs) -> Int[np.ndarray, " k"]:
        """`(k,)` int64 indices into `edges` of the vertex pairs `(k, 2)`, or -1 where no such edge exists."""
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        lo, hi = pairs.min(axis=1), pairs.max(axis=1)
        inside = (lo >= 0) & (hi < self.n_vertices)
        keys = np.where(inside, lo, 0) * np.int64(self.n_vertices) + np.where(inside, hi, 0)
        table = self.edge_keys
        where = np.clip(np.searchsorted(table, keys), 0, max(len(table) - 1, 0))
        found = inside & (len(table) > 0) & (table[where] == keys)
        return np.where(found, where, -1)

    def with_tags(self, **tags) -> "Mesh":
        """A mesh of the same topology with some tags replaced (the constructor's keywords: `edge_sharpness`,
        `vertex_sharpness`, `holes`, `boundary`, `crease_method`, `triangle_rule`). The topology is not
        checked or derived again: the relations computed so far are shared."""
        allowed = ("edge_sharpness", "vertex_sharpness", "holes", "boundary", "crease_method", "triangle_rule")
        unknown = set(tags) - set(allowed)
        if unknown:
            raise TypeError(f"with_tags() got unexpected keywords {sorted(unknown)}; allowed: {allowed}")
        options = {name: tags.get(name, getattr(self, name)) for name in ("boundary", "crease_method", "triangle_rule")}
        known = {name: self.__dict__[name] for name in DERIVABLE_RELATIONS if name in self.__dict__}
        mesh = Mesh.unchecked(self.face_verts, self.face_sizes, self.n_vertices, relations=known, **options)
        mesh._set_tags(
            tags.get("edge_sharpness", self._edge_sharpness),
            tags.get("vertex_sharpness", self._vertex_sharpness),
            tags.get("holes", self._holes),
        )
        return mesh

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
        mesh = Mesh.unchecked(
            self.face_verts[np.repeat(keep, self.face_sizes)],
            self.face_sizes[keep],
            self.n_vertices,
            vertex_sharpness=self._vertex_sharpness,
            boundary=self.boundary,
            crease_method=self.crease_method,
            triangle_rule=self.triangle_rule,
        )
        if self.edge_sharpness.any():
            object.__setattr__(mesh, "_edge_sharpness", readonly(self.edge_sharpness[self.edge_index(mesh.edges)]))
        return mesh


def effective_holes(mesh: Mesh) -> Bool[np.ndarray, " n_faces"]:
    """`(n_faces,)` bool: the faces that produce no surface, `mesh.holes` plus the faces `boundary="none"` drops.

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


def _size_name(size: int) -> str:
    return {3: "tris", 4: "quads"}.get(size, f"{size}-gons")
