"""`LimitSurface(mesh, levels=k)`: the Catmull-Clark limit surface as an equinox layer.

Built on the limit layer: `LimitOperator` (limit stencils at the level-`k` vertices, composed with `k`
levels of refinement) for the default call, `LimitEvaluator` (exact evaluation at Ptex `(chart, u, v)`) for
derivatives, curvature, quadrature and sampling. With sharpness given at call time the points are refined
`k` levels by `SharpnessRefinement` and then pushed to the limit by the smooth limit masks of the level-`k`
mesh: after `k >= s` levels a semi-sharp crease of sharpness `s` has decayed to smooth, so this is exact.
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int, PRNGKeyArray

from .._errors import InputError
from .._limit.evaluator import LimitEvaluator
from .._limit.limit_operator import LimitOperator, limit_operator
from .._operators.vectors import safe_normalize
from .._refinement.hierarchy import hierarchy
from .._topology.mesh import Mesh, effective_holes
from .batching import check_points_shape, is_traced, map_batch
from .geometry import Curvature, curvature, safe_norm
from .sharpness import SharpnessRefinement
from .subdivide import apply_operator, sharp_refine, surface_faces

__all__ = ["LimitSurface", "SurfaceSamples"]


class SurfaceSamples(NamedTuple):
    """Random points of a limit surface, from `LimitSurface.sample`.

    **Attributes:**

    - `position`: `(*batch, n, d)`, differentiable in the control points (the parameters are fixed samples).
    - `normal`: `(*batch, n, 3)` unit normals.
    - `chart`, `u`, `v`: `(*batch, n)` where the points lie (Ptex chart, parameters in `[0, 1]`).
    - `weight`: `(*batch, n)` area weights: `sum(weight * f(position))` is an unbiased estimate of the
      integral of `f` over the surface (`sum(weight)` of its area), differentiable in the control points.
    """

    position: Float[Array, "*batch n d"]
    normal: Float[Array, "*batch n 3"]
    chart: Int[Array, "*batch n"]
    u: Float[Array, "*batch n"]
    v: Float[Array, "*batch n"]
    weight: Float[Array, "*batch n"]


def _quadrature(charts: np.ndarray, cells: int, order: int) -> tuple[np.ndarray, ...]:
    """Tensor Gauss-Legendre rule of `order x order` points in each of `cells x cells` cells of every chart."""
    nodes, weights = np.polynomial.legendre.leggauss(order)
    nodes, weights = (nodes + 1.0) / 2.0, weights / 2.0
    steps = (np.arange(cells)[:, None] + nodes[None, :]).reshape(-1) / cells  # (cells * order,)
    step_w = np.tile(weights, cells) / cells
    u, v = np.meshgrid(steps, steps, indexing="ij")
    w = np.outer(step_w, step_w)
    k = u.size
    return (np.repeat(charts, k), np.tile(u.reshape(-1), len(charts)), np.tile(v.reshape(-1), len(charts)),
            np.tile(w.reshape(-1), len(charts)))


@eqx.filter_jit
def _normals(limit: LimitOperator, x):
    return limit.normals(x)


@eqx.filter_jit
def _sample(surface: "LimitSurface", x, key, n: int, side: int) -> SurfaceSamples:
    """`LimitSurface.sample`, compiled once per shape (so eager calls do not dispatch many small ops)."""
    if x.ndim == 2:
        return surface._sample_one(x, key, n, side)
    batch = x.shape[:-2]
    keys = jax.random.split(key, int(np.prod(batch)))
    flat = x.reshape((-1,) + x.shape[-2:])
    out = jax.vmap(lambda p, k: surface._sample_one(p, k, n, side))(flat, keys)
    return jax.tree.map(lambda a: a.reshape(batch + a.shape[1:]), out)


class LimitSurface(eqx.Module):
    """The limit surface of a fixed cage topology as an equinox layer: limit points, normals, exact
    derivatives and curvature, surface integrals and area-uniform sampling, all differentiable in the
    control points (and the limit points in the sharpness).

    `surf = ccjax.LimitSurface(mesh, levels=k)` builds the tables on the host once. With control points `x`
    of shape `(n_vertices, d)` or `(*batch, n_vertices, d)`:

    - `surf(x)`: the limit positions `(*batch, n_k, d)` of the level-`k` vertices (a mesh with `surf.faces`
      that lies on the limit surface); `surf(x, edge_sharpness=s, vertex_sharpness=c)` with sharpness that
      replaces the mesh's tags, differentiable in `s` and `c` (see below);
    - `surf.normals(x, ...)`: unit limit normals at those vertices (`d = 3`);
    - `surf.evaluate(x, chart, u, v, derivatives=1)`: exact evaluation (`LimitEvaluator`) at Ptex points;
    - `surf.curvature(x, chart, u, v)`: mean and Gaussian curvature from exact second derivatives;
    - `surf.area(x)`, `surf.volume(x)`, `surf.thin_plate_energy(x)`: integrals over the limit surface by
      Gauss-Legendre quadrature in every chart (`quadrature=(cells, order)`; the volume is exact on regular
      patches for `order >= 4`);
    - `surf.sample(x, key, n)`: `n` random points, uniform in area, reparameterised (the `(chart, u, v)` are
      drawn without gradient, the positions are differentiable functions of `x`).

    Same transformations, dtypes, batching and pytree behaviour as `Subdivide`.

    Sharpness: the mesh's own tags (semi-sharp and infinitely sharp creases and corners, at any level) are exact
    in `surf(x)`, `surf.normals(x)` and the chart-based methods.
    Sharpness given at call time must be `<= levels`: concrete larger values raise `InputError`, traced
    ones are clamped to `levels`.

    **Attributes:** `limit` (`LimitOperator` of the mesh, tags baked in), `masks` (`LimitOperator` of the
    untagged level-`k` mesh, for the sharpness path), `sharpness` (`SharpnessRefinement` or `None`),
    `evaluator` (`LimitEvaluator` or `None`), `faces (n_faces_k, 4)` int32, quadrature points and weights,
    `surface_charts` (the charts that are not holes), `levels`, `n_vertices`.
    """

    limit: LimitOperator
    masks: LimitOperator | None
    sharpness: SharpnessRefinement | None
    evaluator: LimitEvaluator | None
    faces: Int[Array, "n_faces k"]
    quad_chart: Int[Array, " q"]
    quad_u: Float[Array, " q"]
    quad_v: Float[Array, " q"]
    quad_weight: Float[Array, " q"]
    surface_charts: Int[Array, " n_surface_charts"]
    levels: int = eqx.field(static=True)
    n_vertices: int = eqx.field(static=True)
    unsupported: str = eqx.field(static=True)

    def __init__(
        self,
        mesh: Mesh,
        levels: int,
        *,
        sharpness: bool = True,
        evaluator: bool = True,
        quadrature: tuple[int, int] = (1, 4),
        dtype=None,
    ):
        """**Arguments:**

        - `mesh`: the cage's `Mesh` (any polygons, boundaries and holes; semi-sharp tags up to `levels`).
        - `levels`: level `k >= 0` whose vertices `surf(x)` pushes to the limit.
        - `sharpness`: build the sharpness path (`edge_sharpness=` / `vertex_sharpness=` at call time).
        - `evaluator`: build the `LimitEvaluator` (chart-based methods).
        - `quadrature`: `(cells, order)`: `order x order` Gauss points in each of `cells x cells` cells per chart.
        - `dtype`: dtype of the device tables (default: JAX's default float).
        """
        if not isinstance(mesh, Mesh):
            raise TypeError(f"LimitSurface takes a ccjax.Mesh, got {type(mesh).__name__}")
        refinement = hierarchy(mesh, levels)
        self.levels, self.n_vertices = refinement.levels, mesh.n_vertices
        self.limit = limit_operator(mesh, levels, dtype=dtype)
        if sharpness:
            untagged = refinement.mesh.with_tags(edge_sharpness=None, vertex_sharpness=None)
            self.masks = limit_operator(untagged, 0, dtype=dtype)
            self.sharpness = SharpnessRefinement.build(refinement.meshes)
        else:
            self.masks = self.sharpness = None
        self.unsupported = "" if evaluator else "this LimitSurface was built with evaluator=False"
        self.evaluator = LimitEvaluator(mesh, dtype=dtype) if evaluator else None
        self.faces = jnp.asarray(surface_faces(refinement.mesh), dtype=jnp.int32)
        chart_face, _ = mesh.ptex_faces()
        charts = np.flatnonzero(~effective_holes(mesh)[chart_face])
        cells, order = quadrature
        chart, u, v, w = _quadrature(charts, int(cells), int(order))
        self.quad_chart = jnp.asarray(chart, dtype=jnp.int32)
        self.quad_u, self.quad_v, self.quad_weight = (jnp.asarray(a, dtype=dtype) for a in (u, v, w))
        self.surface_charts = jnp.asarray(charts, dtype=jnp.int32)

    # ----------------------------------------------------------------------------- at the level-k vertices

    def __call__(
        self,
        x: Float[ArrayLike, "*batch n_vertices d"],
        edge_sharpness: Float[ArrayLike, "*batch n_edges"] | None = None,
        vertex_sharpness: Float[ArrayLike, "*batch n_vertices"] | None = None,
    ) -> Float[Array, "*batch n_k d"]:
        """Limit positions of the level-`k` vertices.

        **Arguments:** `x (*batch, n_vertices, d)`; optional `edge_sharpness (*batch, n_edges)` and
        `vertex_sharpness (*batch, n_vertices)` replacing the mesh's tags.

        **Returns:** `(*batch, n_k, d)`, of `x`'s dtype.
        """
        position = lambda limit, points: apply_operator(limit.position, points)  # noqa: E731
        return self._at_vertices("LimitSurface", position, x, edge_sharpness, vertex_sharpness)

    def normals(
        self,
        x: Float[ArrayLike, "*batch n_vertices 3"],
        edge_sharpness: Float[ArrayLike, "*batch n_edges"] | None = None,
        vertex_sharpness: Float[ArrayLike, "*batch n_vertices"] | None = None,
    ) -> Float[Array, "*batch n_k 3"]:
        """Unit limit normals of the level-`k` vertices (outward for counter-clockwise faces).

        **Arguments:** as `__call__`, with `d = 3`. **Returns:** `(*batch, n_k, 3)`.
        """
        return self._at_vertices("LimitSurface.normals", _normals, x, edge_sharpness, vertex_sharpness)

    def _at_vertices(self, what: str, apply, x, edge_sharpness, vertex_sharpness):
        """`apply(limit_operator, points)` at the level-`k` vertices: with the mesh's own tags (`self.limit` on
        the control points), or with the sharpness given (`self.masks` on the sharpness path's level-`k`
        points)."""
        if edge_sharpness is None and vertex_sharpness is None:
            return apply(self.limit, check_points_shape(x, self.n_vertices, what))
        return apply(self.masks, self._sharp_points(x, edge_sharpness, vertex_sharpness))

    def _sharp_points(self, x, edge_sharpness, vertex_sharpness):
        if self.sharpness is None:
            raise InputError("this LimitSurface was built with sharpness=False: it takes no edge/vertex sharpness")
        cap = float(self.levels)
        for name, values in (("edge_sharpness", edge_sharpness), ("vertex_sharpness", vertex_sharpness)):
            if values is not None and not is_traced(values) and np.asarray(values).size:
                top = float(np.max(np.asarray(values)))
                if top > cap:
                    raise InputError(
                        f"LimitSurface: {name} up to {top} needs levels >= {int(np.ceil(top))} to reach the limit "
                        f"(this surface has levels={self.levels}; the sharpness path refines `levels` levels, then applies smooth masks)"
                    )
        clamp = (lambda s: None if s is None else jnp.minimum(jnp.asarray(s), cap))
        return sharp_refine(self.sharpness, x, clamp(edge_sharpness), clamp(vertex_sharpness), "LimitSurface")

    # --------------------------------------------------------------------------------- at chart points

    def evaluate(
        self,
        x: Float[ArrayLike, "*batch n_vertices d"],
        chart: Int[ArrayLike, "*batch n"],
        u: Float[ArrayLike, "*batch n"],
        v: Float[ArrayLike, "*batch n"],
        derivatives: int = 1,
    ):
        """Exact limit positions and derivatives at Ptex points (`LimitEvaluator.evaluate`), batched.

        **Arguments:** `x (*batch, n_vertices, d)`; `chart`, `u`, `v`: `(*batch, n)` (batch axes broadcast);
        `derivatives`: 0, 1 or 2.

        **Returns:** `LimitPosition`, `LimitFirstDerivatives` or `LimitSecondDerivatives`, fields `(*batch, n, d)`.
        """
        evaluator = self._evaluator("evaluate")
        x = check_points_shape(x, self.n_vertices, "LimitSurface.evaluate")
        chart, u, v = jnp.asarray(chart), jnp.asarray(u, x.dtype), jnp.asarray(v, x.dtype)
        return map_batch(lambda p, c, a, b: evaluator.evaluate(p, c, a, b, derivatives), x, chart, u, v,
                         sample_ndims=(1, 1, 1))

    def curvature(
        self,
        x: Float[ArrayLike, "*batch n_vertices 3"],
        chart: Int[ArrayLike, "*batch n"],
        u: Float[ArrayLike, "*batch n"],
        v: Float[ArrayLike, "*batch n"],
    ) -> Curvature:
        """Mean and Gaussian curvature (and the unit normal) at Ptex points, from exact second derivatives.

        **Arguments:** as `evaluate`, with `d = 3`. **Returns:** a `Curvature` (`ccjax.curvature`).
        """
        return curvature(self.evaluate(x, chart, u, v, derivatives=2))

    def area(self, x: Float[ArrayLike, "*batch n_vertices 3"]) -> Float[Array, "*batch"]:
        """Area of the limit surface (quadrature). **Returns:** `(*batch,)`."""
        d = self._at_quadrature(x, 1)
        return self._integrate(safe_norm(jnp.cross(d.du, d.dv)))

    def volume(self, x: Float[ArrayLike, "*batch n_vertices 3"]) -> Float[Array, "*batch"]:
        """Signed volume enclosed by a closed limit surface (quadrature of `p . (du x dv) / 3`; positive for
        counter-clockwise faces). **Returns:** `(*batch,)`."""
        d = self._at_quadrature(x, 1)
        return self._integrate(jnp.sum(d.position * jnp.cross(d.du, d.dv), axis=-1) / 3.0)

    def thin_plate_energy(self, x: Float[ArrayLike, "*batch n_vertices d"]) -> Float[Array, "*batch"]:
        """Parametric thin-plate energy `sum over charts of the integral of |p_uu|^2 + 2 |p_uv|^2 + |p_vv|^2
        du dv` (quadrature). **Returns:** `(*batch,)`."""
        d = self._at_quadrature(x, 2)
        dense = jnp.sum(d.duu * d.duu + 2.0 * d.duv * d.duv + d.dvv * d.dvv, axis=-1)
        return self._integrate(dense)

    def sample(
        self, x: Float[ArrayLike, "*batch n_vertices 3"], key: PRNGKeyArray, n: int, *, resolution: int = 2
    ) -> SurfaceSamples:
        """`n` random points uniformly distributed in area over the limit surface, reparameterised.

        Every chart is cut into `2^resolution x 2^resolution` cells; a cell is drawn with probability
        proportional to its area (the area element at its centre, without gradient) and the point uniformly
        in it; `weight` corrects for the remaining variation of the area element inside the cell. The
        positions (and weights) are differentiable in `x`; the draws are not.

        **Arguments:** `x (*batch, n_vertices, 3)`; `key` a `jax.random` key (split over the batch); `n`;
        `resolution`.

        **Returns:** `SurfaceSamples` with `(*batch, n)` leading axes.
        """
        self._evaluator("sample")
        x = check_points_shape(x, self.n_vertices, "LimitSurface.sample")
        return _sample(self, x, key, int(n), 2 ** int(resolution))

    # ---------------------------------------------------------------------------------------- private

    def _evaluator(self, what: str) -> LimitEvaluator:
        if self.evaluator is None:
            raise NotImplementedError(f"LimitSurface.{what}: {self.unsupported}")
        return self.evaluator

    def _at_quadrature(self, x, derivatives: int):
        evaluator = self._evaluator("quadrature")
        x = check_points_shape(x, self.n_vertices, "LimitSurface")
        chart, u, v = self.quad_chart, self.quad_u.astype(x.dtype), self.quad_v.astype(x.dtype)
        return map_batch(lambda p: evaluator.evaluate(p, chart, u, v, derivatives), x, sample_ndims=())

    def _integrate(self, values: Float[Array, "*batch q"]) -> Float[Array, "*batch"]:
        weight = jax.lax.stop_gradient(self.quad_weight).astype(values.dtype)
        return jnp.sum(values * jnp.broadcast_to(weight, values.shape), axis=-1)

    def _sample_one(self, x, key, n: int, side: int) -> SurfaceSamples:
        evaluator = self.evaluator
        dtype = x.dtype
        per_chart = side * side
        cell = jnp.arange(self.surface_charts.shape[0] * per_chart)
        chart = self.surface_charts[cell // per_chart]
        i, j = (cell % per_chart) // side, cell % side
        centre_u = (i.astype(dtype) + 0.5) / side
        centre_v = (j.astype(dtype) + 0.5) / side
        fixed = evaluator.evaluate(jax.lax.stop_gradient(x), chart, centre_u, centre_v, derivatives=1)
        cell_area = safe_norm(jnp.cross(fixed.du, fixed.dv)) / per_chart
        # Inverse-CDF draw of the cells (categorical sampling would draw n x n_cells Gumbel variables).
        cdf = jnp.cumsum(cell_area)
        pick_key, offset_key = jax.random.split(key)
        level = jax.random.uniform(pick_key, (n,), dtype=dtype) * cdf[-1]
        picked = jnp.minimum(jnp.searchsorted(cdf, level, side="right"), cdf.shape[0] - 1)
        offset = jax.random.uniform(offset_key, (n, 2), dtype=dtype)
        u = (i[picked].astype(dtype) + offset[:, 0]) / side
        v = (j[picked].astype(dtype) + offset[:, 1]) / side
        u, v = jnp.clip(u, 0.0, 1.0), jnp.clip(v, 0.0, 1.0)
        d = evaluator.evaluate(x, chart[picked], u, v, derivatives=1)
        normal = jnp.cross(d.du, d.dv)
        jacobian = safe_norm(normal)
        probability = cell_area[picked] / jnp.sum(cell_area)  # of the cell; the point is uniform in it
        weight = jacobian / (probability * per_chart) / n
        return SurfaceSamples(d.position, safe_normalize(normal), chart[picked], u, v, weight)
