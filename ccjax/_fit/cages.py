"""Generic starting cages for scans without a cage of their own: a quad sphere fitted to the points."""

import numpy as np
from jaxtyping import Float

from .._errors import InputError
from .._inputs import check_integer, check_number, check_points
from .._topology.mesh import Mesh

__all__ = ["enclosing_sphere_cage", "sphere_cage"]


def sphere_cage(n: int = 9) -> tuple[Mesh, Float[np.ndarray, "n_vertices 3"]]:
    """A quad sphere: each face of a cube split into `n x n` quads, projected onto the unit sphere.

    **Arguments:**

    - `n`: quads per cube edge (`>= 1`).

    **Returns:** `(mesh, positions)` with `6 n^2` quads and `6 n^2 + 2` vertices (8 of valence 3, the rest
    regular), consistently oriented outward. `n = 9` gives 486 faces.
    """
    n = check_integer(n, "n", 1, integral_floats=True)
    t = np.linspace(-1.0, 1.0, n + 1)
    a, b = np.meshgrid(t, t, indexing="ij")
    a, b = a.ravel(), b.ravel()
    one = np.ones_like(a)
    # Each cube face as (point, e1, e2) with e1 x e2 pointing outward.
    faces_xyz = [
        np.stack([one, a, b], 1), np.stack([-one, b, a], 1),
        np.stack([b, one, a], 1), np.stack([a, -one, b], 1),
        np.stack([a, b, one], 1), np.stack([b, a, -one], 1),
    ]
    grid = np.concatenate(faces_xyz)
    key = np.round(grid * n).astype(np.int64)
    _, index, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    points = grid[index]
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    local = np.stack([i * (n + 1) + j, (i + 1) * (n + 1) + j, (i + 1) * (n + 1) + j + 1, i * (n + 1) + j + 1], -1)
    local = local.reshape(-1, 4)
    block = (n + 1) ** 2
    quads = np.concatenate([inverse[f * block + local] for f in range(6)])
    positions = points / np.linalg.norm(points, axis=1, keepdims=True)
    mesh = Mesh(quads, len(positions))
    return mesh, positions


def enclosing_sphere_cage(
    target_points: Float[np.ndarray, "n 3"], n: int = 9, *, inflate: float = 1.15
) -> tuple[Mesh, Float[np.ndarray, "n_vertices 3"]]:
    """A quad sphere (`sphere_cage(n)`) stretched to the targets' principal axes: a generic poor start.

    The sphere is centred on the centroid, aligned with the principal axes of the points and scaled per axis
    to `inflate` x the points' RMS radius along that axis times `sqrt(3)` (a uniform ball's extent).

    **Arguments:**

    - `target_points`: `(n, 3)` points to enclose.
    - `n`: quads per cube edge of the sphere.
    - `inflate`: the margin factor of the radii.

    **Returns:** `(mesh, positions)` as `sphere_cage(n)`.
    """
    points = check_points(target_points)
    inflate = check_number(inflate, "inflate", minimum=0.0, strict_minimum=True)
    mesh, sphere = sphere_cage(n)
    if len(points) < 4:
        raise InputError(f"enclosing_sphere_cage needs at least 4 target points, got {len(points)}")
    centre = points.mean(axis=0)
    centred = points - centre
    _, sigma, axes = np.linalg.svd(centred, full_matrices=False)
    spread = sigma / np.sqrt(len(points))
    if not spread.max() > 0:
        raise InputError(f"enclosing_sphere_cage: the {len(points)} target points coincide")
    radii = inflate * np.sqrt(3.0) * spread
    return mesh, centre + (sphere * radii) @ axes
