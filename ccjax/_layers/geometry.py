"""Differentiable geometry of polygon meshes and of the limit surface (JAX).

Mesh functions take points `(*batch, n_vertices, 3)` and faces `(n_faces, k)` (int; `Subdivide.faces`,
`LimitSurface.faces`: quads) and return per-face, per-vertex or per-sample values with the batch axes in
front. Each polygon is measured as the fan of triangles from its centroid to its sides, which is exact for
planar polygons, does not depend on which corner a face starts at, and for closed meshes gives the volume
enclosed by that triangulation (positive for counter-clockwise faces seen from outside).

`curvature` turns exact limit derivatives (`LimitEvaluator.evaluate(..., derivatives=2)`) into mean and
Gaussian curvature through the first and second fundamental forms.
"""

from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, Int

from .._errors import InputError
from .._operators.vectors import safe_normalize

__all__ = [
    "Curvature",
    "curvature",
    "enclosed_volume",
    "face_normals",
    "laplacian_energy",
    "safe_norm",
    "surface_area",
    "vertex_normals",
]


def _corners(points, faces) -> tuple[Array, Array]:
    """`(p (*batch, F, k, 3), centroid (*batch, F, 1, 3))` after checking shapes."""
    points = jnp.asarray(points)
    faces = jnp.asarray(faces)
    if points.ndim < 2 or points.shape[-1] != 3 or not jnp.issubdtype(points.dtype, jnp.floating):
        raise InputError(f"points must be a floating array of shape (*batch, n_vertices, 3), got {points.shape}")
    if faces.ndim != 2 or faces.shape[1] < 3 or not jnp.issubdtype(faces.dtype, jnp.integer):
        raise InputError(f"faces must be an int array of shape (n_faces, k >= 3), got {faces.shape} {faces.dtype}")
    p = points[..., faces, :]
    return p, jnp.mean(p, axis=-2, keepdims=True)


def _fan(points, faces) -> tuple[Array, Array, Array]:
    """The centroid-fan triangles of every face: `(centroid, a, b)`, each `(*batch, F, k, 3)`."""
    p, c = _corners(points, faces)
    return jnp.broadcast_to(c, p.shape), p, jnp.roll(p, -1, axis=-2)


def _vector_areas(points, faces) -> Float[Array, "*batch n_faces 3"]:
    c, a, b = _fan(points, faces)
    return 0.5 * jnp.sum(jnp.cross(a - c, b - c), axis=-2)


def face_normals(
    points: Float[ArrayLike, "*batch n_vertices 3"], faces: Int[ArrayLike, "n_faces k"]
) -> Float[Array, "*batch n_faces 3"]:
    """Unit normals of the faces (of their vector areas; outward for counter-clockwise faces).

    **Arguments:** `points (*batch, n_vertices, 3)`, `faces (n_faces, k)`.

    **Returns:** `(*batch, n_faces, 3)`, zero for degenerate faces.
    """
    return safe_normalize(_vector_areas(points, faces))


def vertex_normals(
    points: Float[ArrayLike, "*batch n_vertices 3"], faces: Int[ArrayLike, "n_faces k"]
) -> Float[Array, "*batch n_vertices 3"]:
    """Unit vertex normals: the area-weighted mean of the normals of the faces around each vertex.

    **Arguments:** `points (*batch, n_vertices, 3)`, `faces (n_faces, k)`.

    **Returns:** `(*batch, n_vertices, 3)`, zero at vertices of no face.
    """
    points = jnp.asarray(points)
    faces = jnp.asarray(faces)
    areas = _vector_areas(points, faces)  # (*batch, F, 3)
    spread = jnp.broadcast_to(areas[..., :, None, :], areas.shape[:-1] + (faces.shape[1], 3))
    total = jnp.zeros(points.shape, areas.dtype).at[..., faces.reshape(-1), :].add(
        spread.reshape(spread.shape[:-3] + (-1, 3))
    )
    return safe_normalize(total)


def surface_area(
    points: Float[ArrayLike, "*batch n_vertices 3"], faces: Int[ArrayLike, "n_faces k"]
) -> Float[Array, "*batch"]:
    """Total area of the faces (each as the fan of triangles from its centroid).

    **Arguments:** `points (*batch, n_vertices, 3)`, `faces (n_faces, k)`.

    **Returns:** `(*batch,)`.
    """
    c, a, b = _fan(points, faces)
    return 0.5 * jnp.sum(safe_norm(jnp.cross(a - c, b - c)), axis=(-2, -1))


def enclosed_volume(
    points: Float[ArrayLike, "*batch n_vertices 3"], faces: Int[ArrayLike, "n_faces k"]
) -> Float[Array, "*batch"]:
    """Signed volume enclosed by a closed mesh (divergence theorem on the centroid fans; positive when the
    faces run counter-clockwise seen from outside). For an open mesh it is the volume of the cone from the
    origin, which depends on the origin.

    **Arguments:** `points (*batch, n_vertices, 3)`, `faces (n_faces, k)`.

    **Returns:** `(*batch,)`.
    """
    c, a, b = _fan(points, faces)
    return jnp.sum(c * jnp.cross(a, b), axis=(-3, -2, -1)) / 6.0


def laplacian_energy(
    points: Float[ArrayLike, "*batch n_vertices d"], faces: Int[ArrayLike, "n_faces k"]
) -> Float[Array, "*batch"]:
    """Discrete thin-plate (membrane-bending) energy `sum_v |L x_v|^2` of the uniform Laplacian.

    `L x_v` is the mean of `v`'s neighbours along face sides minus `x_v`; each side counts once per face
    it borders, so interior neighbours weigh 1 and boundary neighbours 1/2. Zero exactly when every vertex
    is the mean of its neighbours (a flat regular grid); vertices of no face contribute nothing.

    **Arguments:** `points (*batch, n_vertices, d)` (any `d`), `faces (n_faces, k)`.

    **Returns:** `(*batch,)`.
    """
    points = jnp.asarray(points)
    faces = jnp.asarray(faces)
    p = points[..., faces, :]  # (*batch, F, k, d)
    around = jnp.roll(p, -1, axis=-2) + jnp.roll(p, 1, axis=-2)
    flat = faces.reshape(-1)
    shape = points.shape
    sums = jnp.zeros(shape, points.dtype).at[..., flat, :].add(around.reshape(around.shape[:-3] + (-1, shape[-1])))
    counts = jnp.zeros(shape[-2], points.dtype).at[flat].add(2.0).reshape((1,) * (points.ndim - 2) + (-1, 1))
    used = counts > 0
    lap = jnp.where(used, sums / jnp.where(used, counts, 1.0) - points, 0.0)
    return jnp.sum(lap * lap, axis=(-2, -1))


def _tiny(dtype) -> float:
    return float(jnp.finfo(dtype).tiny)


def safe_norm(v: Float[Array, "*batch d"]) -> Float[Array, " *batch"]:
    """`|v|` along the last axis, with a zero (never NaN) gradient where `v = 0`."""
    sq = jnp.sum(v * v, axis=-1)
    nonzero = sq > 0
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)


class Curvature(NamedTuple):
    """Curvature of a surface at sample points.

    **Attributes:** `mean`, `gaussian`: `(*batch, n)`; `normal`: `(*batch, n, 3)` unit normals. Mean
    curvature `(k1 + k2) / 2` is positive where the surface curves away from its normal (a sphere with
    outward normals has `mean = 1 / r`, `gaussian = 1 / r^2`).
    """

    mean: Float[Array, "*batch n"]
    gaussian: Float[Array, "*batch n"]
    normal: Float[Array, "*batch n 3"]


def curvature(derivatives) -> Curvature:
    """Mean and Gaussian curvature from exact first and second derivatives of a parametric surface.

    **Arguments:** `derivatives`, with fields `du, dv, duu, duv, dvv`, each `(*batch, n, 3)` (a
    `LimitSecondDerivatives` from `LimitEvaluator.evaluate(..., derivatives=2)`).

    **Returns:** a `Curvature`. Where the parametrisation is singular (`|du x dv| = 0`: exactly at
    extraordinary vertices, where Catmull-Clark surfaces have no curvature in general) both values are 0.
    """
    du, dv = derivatives.du, derivatives.dv
    duu, duv, dvv = derivatives.duu, derivatives.duv, derivatives.dvv
    normal = safe_normalize(jnp.cross(du, dv))
    e, f, g = (jnp.sum(a * b, axis=-1) for a, b in ((du, du), (du, dv), (dv, dv)))
    l, m, n = (jnp.sum(a * normal, axis=-1) for a in (duu, duv, dvv))
    det = e * g - f * f
    regular = det > 1e3 * _tiny(det.dtype)
    safe = jnp.where(regular, det, 1.0)
    gaussian = jnp.where(regular, (l * n - m * m) / safe, 0.0)
    mean = jnp.where(regular, -(e * n - 2.0 * f * m + g * l) / (2.0 * safe), 0.0)
    return Curvature(mean, gaussian, normal)
