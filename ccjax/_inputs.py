"""Validation of numeric input on the host: control points and target points (shapes, dtypes, NaN/Inf).

Both checks run before anything reaches JAX, so bad input gets an `InputError` naming the offending rows
instead of a NaN deep inside a compiled function.
"""

import numpy as np
from jaxtyping import Float

from ._errors import InputError, list_some

__all__ = ["check_points", "check_positions"]


def check_positions(mesh, positions) -> Float[np.ndarray, "n_vertices d"]:
    """Validates control points for `mesh` (anything with `n_vertices`): shape `(n_vertices, d)`, all finite.

    **Returns:** the positions as a float64 numpy array. Raises `InputError` naming the bad vertices.
    """
    points = np.asarray(positions)
    if points.dtype == object or not (np.issubdtype(points.dtype, np.number) or points.dtype == bool):
        raise InputError(f"positions must be a numeric array of shape (n_vertices, d), got dtype {points.dtype}")
    points = points.astype(np.float64)
    if points.ndim != 2 or points.shape[0] != mesh.n_vertices:
        raise InputError(f"positions must have shape (n_vertices, d) = ({mesh.n_vertices}, d), got {points.shape}")
    bad = np.flatnonzero(~np.isfinite(points).all(axis=1))
    if bad.size:
        raise InputError(f"positions contain NaN or Inf at {bad.size} vertex/vertices: " + list_some(bad))
    return points


def check_points(points, name: str = "target_points") -> Float[np.ndarray, "n 3"]:
    """Validates target points: shape `(n, 3)`, `n >= 1`, all finite. Returns them as float64."""
    array = np.asarray(points)
    if array.dtype == object or not (np.issubdtype(array.dtype, np.number) or array.dtype == bool):
        raise InputError(f"{name}: target points must be a numeric array of shape (n, 3), got dtype {array.dtype}")
    array = array.astype(np.float64)
    if array.ndim != 2 or array.shape[1] != 3:
        raise InputError(f"{name}: target points must have shape (n, 3), got {array.shape}")
    if len(array) == 0:
        raise InputError(f"{name}: the scan has no points")
    bad = np.flatnonzero(~np.isfinite(array).all(axis=1))
    if bad.size:
        raise InputError(f"{name}: {bad.size} target point(s) with NaN or Inf coordinates: rows " + list_some(bad))
    return array
