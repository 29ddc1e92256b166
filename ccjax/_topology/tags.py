"""Subdivision tags: options, crease and corner sharpness, holes, as the arrays a `Mesh` stores.

Users give tags in several forms (a mapping `{(a, b): s}`, a pair `(elements, values)`, a dense array in the
mesh's order, a list of face indices or a boolean mask); `edge_sharpness`, `vertex_sharpness` and `hole_mask`
turn each into one dense float64 or bool array and reject what cannot be a tag (`TopologyError(BAD_TAG)`
naming the elements: indices out of range or too large for int64, pairs that are not edges, negative or
non-finite sharpness).

Sharpness `s` is a float per edge or vertex: `0` smooth, `0 < s < 10` semi-sharp (smooth again after `ceil(s)`
levels), `s >= 10` infinitely sharp (`INFINITE_SHARPNESS`), as OpenSubdiv's `Sdc::Crease`.
"""

from collections.abc import Callable, Mapping

import numpy as np
from jaxtyping import Bool, Float, Int

from .._errors import InputError, TopologyError, TopologyErrorCode, list_some

__all__ = [
    "BOUNDARY_MODES",
    "CREASE_METHODS",
    "INFINITE_SHARPNESS",
    "TRIANGLE_RULES",
    "check_option",
    "edge_sharpness",
    "hole_mask",
    "index_array",
    "vertex_sharpness",
]

BOUNDARY_MODES = ("none", "edge_only", "edge_and_corner")
CREASE_METHODS = ("uniform", "chaikin")
TRIANGLE_RULES = ("catmark", "smooth")
INFINITE_SHARPNESS = 10.0


def check_option(name: str, value: str, allowed: tuple[str, ...]) -> str:
    """Returns `value` if it is one of `allowed`, else raises `InputError` naming the option."""
    if not isinstance(value, str) or value not in allowed:
        raise InputError(f"{name} must be one of {allowed}, got {value!r}")
    return value


def index_array(values, what: str, *, code: TopologyErrorCode = TopologyErrorCode.BAD_TAG) -> np.ndarray:
    """`values` (any nesting of integers) as an int64 array; a `TopologyError` for non-integers or integers
    outside int64 (`what` names them in the message)."""
    try:
        array = np.asarray(values)
    except (OverflowError, ValueError) as error:  # ragged nesting
        raise TopologyError(code, [], f"{what} must be integers: {error}") from None
    if array.size == 0:
        return np.zeros(array.shape, dtype=np.int64)
    if array.dtype == object:  # Python ints beyond int64, or mixed types
        flat = array.ravel()
        bad = [i for i, x in enumerate(flat) if not _is_int(x) or not -(2**63) <= int(x) < 2**63]
        if bad:
            raise TopologyError(
                code, np.asarray(bad), f"{what} must be integers below 2^63, got " + list_some([flat[i] for i in bad])
            )
        return np.asarray([int(x) for x in flat], dtype=np.int64).reshape(array.shape)
    if array.dtype == bool or not (np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)):
        raise TopologyError(code, [], f"{what} must be integers, got dtype {array.dtype}")
    if np.issubdtype(array.dtype, np.floating):
        bad = np.flatnonzero(~np.isfinite(array) | (array != np.round(array)) | (np.abs(array) >= 2.0**63))
        if bad.size:
            raise TopologyError(code, bad, f"{what} must be integers, got " + list_some(array.ravel()[bad]))
    if array.dtype == np.uint64:
        bad = np.flatnonzero(array.ravel() >= np.uint64(2**63))
        if bad.size:
            raise TopologyError(code, bad, f"{what} must be integers below 2^63, got " + list_some(array.ravel()[bad]))
    return array.astype(np.int64)


def _is_int(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


def edge_sharpness(
    value, n_edges: int, edge_index: Callable[[np.ndarray], np.ndarray], edges: Int[np.ndarray, "n_edges 2"]
) -> Float[np.ndarray, " n_edges"]:
    """Dense `(n_edges,)` crease sharpness from `{(a, b): s}`, `(pairs (k, 2), s (k,) or scalar)`, or an
    `(n_edges,)` array in the mesh's `edges` order. Repeated pairs keep the largest sharpness.

    `edge_index(pairs)` maps vertex pairs to edge indices (`-1` where there is no such edge).
    """
    return _dense(value, n_edges, "edge_sharpness", "edge", edges, _edge_lookup(edge_index))


def vertex_sharpness(value, n_vertices: int) -> Float[np.ndarray, " n_vertices"]:
    """Dense `(n_vertices,)` corner sharpness from `{v: s}`, `(vertices (k,), s)`, or an `(n_vertices,)` array."""
    return _dense(value, n_vertices, "vertex_sharpness", "vertex", np.arange(n_vertices), _vertex_lookup(n_vertices))


def hole_mask(value, n_faces: int) -> Bool[np.ndarray, " n_faces"]:
    """`(n_faces,)` bool from face indices or an `(n_faces,)` bool mask (`None`: no holes)."""
    if value is None:
        return np.zeros(n_faces, dtype=bool)
    if isinstance(value, (list, tuple)) and value and all(isinstance(x, (bool, np.bool_)) for x in value):
        value = np.asarray(value, dtype=bool)  # a mask given as a list
    array = np.asarray(value, dtype=object) if isinstance(value, (list, tuple)) else np.asarray(value)
    if array.dtype == bool:
        if array.shape != (n_faces,):
            raise TopologyError(TopologyErrorCode.BAD_TAG, [],
                                f"holes mask must have shape (n_faces,) = ({n_faces},), got {array.shape}")
        return array.copy()
    faces = _indices_in_range(array, n_faces, "hole", "face")
    mask = np.zeros(n_faces, dtype=bool)
    mask[faces] = True
    return mask


def _indices_in_range(values, size: int, tag: str, kind: str) -> np.ndarray:
    """`(k,)` int64 indices of a `tag`, each in `[0, size)`, else `TopologyError(BAD_TAG)` naming them."""
    indices = index_array(values, f"{tag} {kind} indices").reshape(-1)
    bad = np.flatnonzero((indices < 0) | (indices >= size))
    if bad.size:
        raise TopologyError(
            TopologyErrorCode.BAD_TAG,
            indices[bad],
            f"{tag} names {kind} indices outside [0, {size}): " + list_some(indices[bad]),
        )
    return indices


def _edge_lookup(edge_index):
    def lookup(keys):
        pairs = index_array(keys, "crease vertex pairs")
        if pairs.size % 2 or (pairs.ndim > 1 and pairs.shape[-1] != 2):
            raise TopologyError(TopologyErrorCode.BAD_TAG, [], f"creases must name vertex pairs, got shape {pairs.shape}")
        pairs = pairs.reshape(-1, 2)
        index = edge_index(pairs)
        missing = np.flatnonzero(index < 0)
        if missing.size:
            raise TopologyError(
                TopologyErrorCode.BAD_TAG,
                pairs[missing],
                f"crease names {missing.size} vertex pair(s) that are not edges of the mesh: " + list_some(pairs[missing]),
            )
        return pairs, index

    return lookup


def _vertex_lookup(n_vertices: int):
    def lookup(keys):
        if np.ndim(index_array(keys, "corner vertex indices")) > 1:
            raise TopologyError(TopologyErrorCode.BAD_TAG, [], f"corners must name single vertices, got {keys!r}")
        verts = _indices_in_range(keys, n_vertices, "corner", "vertex")
        return verts, verts

    return lookup


def _dense(value, size: int, name: str, kind: str, elements: np.ndarray, lookup) -> np.ndarray:
    """One dense array from the accepted forms; `lookup(keys) -> (elements, indices)` resolves sparse keys."""
    if value is None:
        return np.zeros(size)
    if isinstance(value, Mapping):
        value = (list(value.keys()), list(value.values()))
    if isinstance(value, tuple) and len(value) == 2:
        keys, indices = lookup(value[0])
        sharp = _sharpness_values(value[1], len(indices), name)
        _check_sharpness(kind, keys, sharp)
        out = np.zeros(size)
        np.maximum.at(out, indices, sharp)
        return out + 0.0  # -0.0 is 0 (equal meshes hash equal)
    array = _sharpness_values(value, None, name)
    if array.shape != (size,):
        raise TopologyError(TopologyErrorCode.BAD_TAG, [],
                            f"{name} array must have shape (n_{_plural(kind)},) = ({size},), got {array.shape}")
    _check_sharpness(kind, elements, array)
    return array + 0.0  # a copy, with -0.0 as 0


def _sharpness_values(value, count: int | None, name: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise TopologyError(TopologyErrorCode.BAD_TAG, [], f"{name} values must be numbers: {error}") from None
    if count is None:
        return array
    if array.ndim == 0 or array.shape == (1,):
        return np.full(count, float(array.reshape(-1)[0]))
    if array.shape != (count,):
        raise TopologyError(
            TopologyErrorCode.BAD_TAG, [], f"{name}: {count} element(s) but {array.size} sharpness value(s)"
        )
    return array


def _check_sharpness(kind: str, elements: np.ndarray, sharpness: np.ndarray) -> None:
    bad = np.flatnonzero(~np.isfinite(sharpness) | (sharpness < 0))
    if bad.size:
        elements = np.asarray(elements)
        raise TopologyError(
            TopologyErrorCode.BAD_TAG,
            elements[bad],
            f"{kind} sharpness must be finite and >= 0; got "
            + list_some([f"{_plain(e)}: {s}" for e, s in zip(elements[bad], sharpness[bad])]),
        )


def _plural(kind: str) -> str:
    return {"vertex": "vertices"}.get(kind, kind + "s")


def _plain(element):
    element = np.asarray(element)
    return element.item() if element.ndim == 0 else tuple(element.tolist())
