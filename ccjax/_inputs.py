"""Validation of numeric input on the host: control points and target points (shapes, dtypes, NaN/Inf).

Both checks run before anything reaches JAX, so bad input gets an `InputError` naming the offending rows
instead of a NaN deep inside a compiled function.
"""

import numpy as np
from jaxtyping import Float

from ._errors import InputError, list_some

__all__ = ["check_integer", "check_number", "check_points", "check_positions", "real_array"]


def check_integer(value, name: str, minimum: int = 0, *, integral_floats: bool = False) -> int:
    """`value` as an int, or an `InputError` naming `name` unless it is an integer `>= minimum` (a bool is not;
    with `integral_floats`, a float such as `2.0` is)."""
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    if integral_floats and isinstance(value, (float, np.floating)) and np.isfinite(value) and value == int(value):
        ok = True
    if not ok or value < minimum:
        kind = {0: "a non-negative integer", 1: "a positive integer"}.get(minimum, f"an integer >= {minimum}")
        raise InputError(f"{name} must be {kind}, got {value!r}")
    return int(value)


def check_number(value, name: str, *, minimum: float | None = None, maximum: float | None = None,
                 strict_minimum: bool = False) -> float:
    """`value` as a float, or an `InputError` naming `name` unless it is a finite real number in the range
    (`> minimum` with `strict_minimum`, else `>= minimum`; `<= maximum`)."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    ok = ok and bool(np.isfinite(value))
    if ok and minimum is not None:
        ok = value > minimum if strict_minimum else value >= minimum
    if ok and maximum is not None:
        ok = value <= maximum
    if not ok:
        low = "" if minimum is None else f"{'>' if strict_minimum else '>='} {minimum:g}"
        high = "" if maximum is None else f"<= {maximum:g}"
        bounds = " and ".join(part for part in (low, high) if part)
        raise InputError(f"{name} must be a finite number{' ' + bounds if bounds else ''}, got {value!r}")
    return float(value)


def real_array(values, what: str, shape: str) -> np.ndarray:
    """`values` as a float64 numpy array, or an `InputError` if they are not real numbers (ragged nesting,
    text, objects, complex numbers); `what` and `shape` name them in the message. Shape is not checked."""
    try:
        array = np.asarray(values)
    except (ValueError, TypeError) as error:  # ragged nesting
        raise InputError(f"{what} must be a numeric array of shape {shape}: {error}") from None
    if array.dtype == object or not (np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)
                                     or array.dtype == bool):
        raise InputError(f"{what} must be a real numeric array of shape {shape}, got dtype {array.dtype}")
    return array.astype(np.float64)


def check_positions(mesh, positions) -> Float[np.ndarray, "n_vertices d"]:
    """Validates control points for `mesh` (anything with `n_vertices`): shape `(n_vertices, d)`, all finite.

    **Returns:** the positions as a float64 numpy array. Raises `InputError` naming the bad vertices.
    """
    points = real_array(positions, "positions", "(n_vertices, d)")
    if points.ndim != 2 or points.shape[0] != mesh.n_vertices:
        raise InputError(f"positions must have shape (n_vertices, d) = ({mesh.n_vertices}, d), got {points.shape}")
    bad = np.flatnonzero(~np.isfinite(points).all(axis=1))
    if bad.size:
        raise InputError(f"positions contain NaN or Inf at {bad.size} vertex/vertices: " + list_some(bad))
    return points


def check_points(points, name: str = "target_points") -> Float[np.ndarray, "n 3"]:
    """Validates target points: shape `(n, 3)`, `n >= 1`, all finite. Returns them as float64."""
    array = real_array(points, f"{name}: target points", "(n, 3)")
    if array.ndim != 2 or array.shape[1] != 3:
        raise InputError(f"{name}: target points must have shape (n, 3), got {array.shape}")
    if len(array) == 0:
        raise InputError(f"{name}: the scan has no points")
    bad = np.flatnonzero(~np.isfinite(array).all(axis=1))
    if bad.size:
        raise InputError(f"{name}: {bad.size} target point(s) with NaN or Inf coordinates: rows " + list_some(bad))
    return array
