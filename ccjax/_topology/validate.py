"""Validation of polygon-mesh topology: the faces a user passes, and the manifold conditions ccjax needs.

`flat_faces` turns user input (a list of vertex lists, or an `(n_faces, k)` integer array) into the flat
`face_verts` + `face_sizes` arrays; `check_topology` checks a mesh built from them. Every check is vectorised
and reports all offenders at once as a `TopologyError` with its code and the offending elements.
"""

from collections.abc import Sequence

import numpy as np
from jaxtyping import Int

from .._errors import InputError, TopologyError, TopologyErrorCode, list_some
from .tags import index_array

__all__ = ["MAX_INDEX", "check_topology", "flat_faces", "vertex_count"]

MAX_INDEX = 2**31 - 2
"""Largest vertex index ccjax accepts: device tables are int32."""

_SPARSE_FACTOR = 64  # an inferred vertex count this many times the corners (plus slack) is taken as a bad index


def flat_faces(faces) -> tuple[Int[np.ndarray, " n_corners"], Int[np.ndarray, " n_faces"]]:
    """`(face_verts, face_sizes)` of faces given as a list of vertex lists or an `(n_faces, k)` int array.

    Raises `InputError` for other containers (a face that is a set, a mapping or a string would give its
    vertices in no meaningful order) and `TopologyError(INDEX_OUT_OF_RANGE)` for indices that are not integers
    or do not fit in int64.
    """
    if isinstance(faces, np.ndarray):
        if faces.ndim != 2:
            raise InputError(f"a faces array must be 2-D (n_faces, k), got shape {faces.shape}")
        verts = index_array(faces, "face vertex indices", code=TopologyErrorCode.INDEX_OUT_OF_RANGE)
        return verts.reshape(-1), np.full(len(faces), faces.shape[1], dtype=np.int64)
    if not isinstance(faces, Sequence) or isinstance(faces, (str, bytes)):
        raise InputError(f"faces must be a list of vertex lists or an (n_faces, k) int array, got {type(faces).__name__}")
    kinds = set(map(type, faces))  # a few types however many faces: checked once each
    if not all(_is_face_type(kind) for kind in kinds):
        bad = [f for f, face in enumerate(faces) if not _is_face_type(type(face))]
        raise InputError(
            f"each face must be a sequence of vertex indices (a list, tuple or 1-D array); faces {list_some(bad)} "
            f"are not ({list_some(sorted({type(faces[f]).__name__ for f in bad}))})"
        )
    try:
        sizes = np.fromiter(map(len, faces), dtype=np.int64, count=len(faces))
    except TypeError:  # a 0-d array
        bad = [f for f, face in enumerate(faces) if np.ndim(face) != 1]
        raise InputError(f"each face must be a sequence of vertex indices; faces {list_some(bad)} are not") from None
    flat = [v for face in faces for v in face]
    verts = index_array(flat, "face vertex indices", code=TopologyErrorCode.INDEX_OUT_OF_RANGE)
    return verts.reshape(-1), sizes


def _is_face_type(kind: type) -> bool:
    if issubclass(kind, np.ndarray):
        return True
    return issubclass(kind, Sequence) and not issubclass(kind, (str, bytes, bytearray))


def vertex_count(face_verts: np.ndarray, n_corners: int, n_vertices: int | None) -> int:
    """The number of vertices: `n_vertices` if given (checked), else `max index + 1` (checked for sanity).

    An index beyond `MAX_INDEX` is an error either way; an inferred count that dwarfs the number of corners
    (a stray huge index, which would allocate gigabytes of per-vertex tables) is an error that says how to
    pass `n_vertices` explicitly if the unused vertices are intended.
    """
    largest = int(face_verts.max()) if face_verts.size else -1
    if largest > MAX_INDEX:
        bad = np.flatnonzero(face_verts > MAX_INDEX)
        raise TopologyError(
            TopologyErrorCode.INDEX_OUT_OF_RANGE,
            face_verts[bad],
            f"vertex indices above {MAX_INDEX} (device tables are int32): " + list_some(face_verts[bad]),
        )
    if n_vertices is not None:
        if isinstance(n_vertices, (bool, np.bool_)) or not isinstance(n_vertices, (int, np.integer)):
            raise InputError(f"n_vertices must be an integer, got {n_vertices!r}")
        if not 0 <= n_vertices <= MAX_INDEX + 1:
            raise InputError(f"n_vertices must be in [0, {MAX_INDEX + 1}], got {n_vertices}")
        return int(n_vertices)
    inferred = largest + 1
    if inferred > _SPARSE_FACTOR * n_corners + 1_000_000:
        raise TopologyError(
            TopologyErrorCode.INDEX_OUT_OF_RANGE,
            [largest],
            f"the faces have {n_corners} corners but index vertex {largest}: the mesh would have "
            f"{inferred} vertices, nearly all unused",
            "If that is intended, pass n_vertices explicitly; otherwise fix the face indices",
        )
    return inferred


def check_topology(mesh) -> None:
    """Raises `TopologyError` unless `mesh` (a `Mesh` built without checks) is a valid oriented manifold.

    Checks, in order: at least one face; every face has 3 or more vertices; indices in `[0, n_vertices)`; no
    vertex twice in a face; no edge with more than two faces; no edge used twice in the same direction
    (inconsistent orientation); no vertex where several fans of faces meet.
    """
    if mesh.n_faces == 0:
        raise TopologyError(TopologyErrorCode.EMPTY_MESH, [], "got 0 faces", "A mesh needs at least one face")
    small = np.flatnonzero(mesh.face_sizes < 3)
    if small.size:
        raise TopologyError(
            TopologyErrorCode.DEGENERATE_FACE,
            small,
            f"{small.size} face(s) with fewer than 3 vertices: faces " + list_some(small),
        )
    bad = np.flatnonzero((mesh.face_verts < 0) | (mesh.face_verts >= mesh.n_vertices))
    if bad.size:
        faces = mesh.corner_face[bad]
        pairs = [f"face {f} uses vertex {v}" for f, v in zip(faces.tolist(), mesh.face_verts[bad].tolist())]
        raise TopologyError(
            TopologyErrorCode.INDEX_OUT_OF_RANGE,
            np.stack([faces, mesh.face_verts[bad]], axis=1),
            (f"valid indices are 0..{mesh.n_vertices - 1}; " if mesh.n_vertices else "the mesh has no vertices; ")
            + list_some(pairs),
        )
    _check_repeated_vertices(mesh)
    _check_edges(mesh)
    _check_vertex_fans(mesh)


def _check_repeated_vertices(mesh) -> None:
    order = np.lexsort((mesh.face_verts, mesh.corner_face))
    same = (np.diff(mesh.corner_face[order]) == 0) & (np.diff(mesh.face_verts[order]) == 0)
    if same.any():
        faces = np.unique(mesh.corner_face[order][1:][same])
        raise TopologyError(
            TopologyErrorCode.REPEATED_VERTEX,
            faces,
            f"{faces.size} face(s) use a vertex twice: faces " + list_some(faces),
            "Degenerate faces are not supported; remove or split them",
        )


def _check_edges(mesh) -> None:
    many = np.flatnonzero(mesh.edge_n_faces > 2)
    if many.size:
        offsets = mesh.edge_corner_offsets
        details = [
            f"edge {tuple(mesh.edges[e].tolist())} at faces {mesh.edge_faces[offsets[e]:offsets[e + 1]].tolist()}"
            for e in many[:10]
        ]
        raise TopologyError(
            TopologyErrorCode.NON_MANIFOLD_EDGE,
            mesh.edges[many],
            f"{many.size} edge(s) with more than two faces: " + "; ".join(details) + (" ..." if many.size > 10 else ""),
            "Non-manifold meshes are not supported",
        )
    interior = np.flatnonzero(mesh.edge_n_faces == 2)
    first = mesh.edge_corners[mesh.edge_corner_offsets[interior]]
    second = mesh.edge_corners[mesh.edge_corner_offsets[interior] + 1]
    same_direction = mesh.face_verts[first] == mesh.face_verts[second]
    if same_direction.any():
        e = interior[same_direction]
        pairs = [
            f"edge {tuple(mesh.edges[i].tolist())} in faces {mesh.corner_face[a]} and {mesh.corner_face[b]}"
            for i, a, b in zip(e[:10], first[same_direction][:10], second[same_direction][:10])
        ]
        raise TopologyError(
            TopologyErrorCode.INCONSISTENT_ORIENTATION,
            mesh.edges[e],
            f"{e.size} edge(s) traversed in the same direction by both faces: "
            + "; ".join(pairs)
            + (" ..." if e.size > 10 else ""),
            "Reorient the faces consistently (e.g. trimesh's fix_normals)",
        )


def _check_vertex_fans(mesh) -> None:
    fans = mesh.vertex_n_fans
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
