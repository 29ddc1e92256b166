"""`LimitEvaluator`: exact evaluation of the Catmull-Clark limit surface at any `(chart, u, v)`, on the device.

The topology work is done once on the host (`patch_tables`: the patches tiling every chart, the table `T0` of
the control points they use, the extraordinary sub-patch tables). Per call:

1. `control_table(points)`: every (sub-)patch as a 17-row grid (16 B-spline control points and a base point,
   see `patch_kernel.patch_sum`), linear in `points`; its cost does not depend on the number of points.
2. Per point `(chart, u, v)`: its cell in the chart (one lookup), `(u, v)` rotated into the patch frame
   (extraordinary corner at the origin) to pick the sub-patch from `n = floor(-log2 max(s, t)) + 1`, and the
   bicubic B-spline of that grid and its derivatives in `(u, v)` directly (`patch_sum`: 17 fused gathers per
   output channel, a single wide scatter-add in reverse mode).
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .._errors import InputError, list_some
from .._operators.stencil import StencilOperator, default_dtype
from .._operators.vectors import safe_normalize
from .._topology.mesh import Mesh
from .patch_kernel import patch_sum
from .patch_tables import patch_tables
from .patches import INVERSE_ROTATIONS, ROTATIONS

__all__ = ["LimitEvaluator", "LimitFirstDerivatives", "LimitPosition", "LimitSecondDerivatives"]


class LimitPosition(NamedTuple):
    """`LimitEvaluator.evaluate(..., derivatives=0)`: limit positions.

    **Attributes:** `position`: `Float[Array, "n d"]`.
    """

    position: Float[Array, "n d"]


class LimitFirstDerivatives(NamedTuple):
    """`LimitEvaluator.evaluate(..., derivatives=1)`: positions and first partial derivatives in `(u, v)`.

    **Attributes:** `position`, `du`, `dv`: each `Float[Array, "n d"]`.
    """

    position: Float[Array, "n d"]
    du: Float[Array, "n d"]
    dv: Float[Array, "n d"]


class LimitSecondDerivatives(NamedTuple):
    """`LimitEvaluator.evaluate(..., derivatives=2)`: positions, first and second partial derivatives.

    **Attributes:** `position`, `du`, `dv`, `duu`, `duv`, `dvv`: each `Float[Array, "n d"]`.
    """

    position: Float[Array, "n d"]
    du: Float[Array, "n d"]
    dv: Float[Array, "n d"]
    duu: Float[Array, "n d"]
    duv: Float[Array, "n d"]
    dvv: Float[Array, "n d"]


_RESULTS = (LimitPosition, LimitFirstDerivatives, LimitSecondDerivatives)

# Argument types of the evaluation methods: control points of the base mesh, and one query per point.
_Points = Float[ArrayLike, "n_vertices d"]
_Charts = Int[ArrayLike, " n"]
_Params = Float[ArrayLike, " n"]


@eqx.filter_jit
def _evaluate_jit(evaluator: "LimitEvaluator", points, chart, u, v, order: int):
    """Compiled once per input shape, so eager calls do not dispatch hundreds of small ops."""
    return evaluator._evaluate(evaluator.control_table(points), chart, u, v, order)


def _clamp01(x: jax.Array) -> jax.Array:
    """Clamps to [0, 1] with derivative 1 at the ends (`jnp.clip` halves it there)."""
    return jnp.where(x < 0.0, 0.0, jnp.where(x > 1.0, 1.0, x))


def _is_traced(*arrays) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in arrays)


class LimitEvaluator(eqx.Module):
    """Exact evaluation of the limit surface of a Catmull-Clark cage at any `(chart, u, v)`.

    Build once on the host: `ev = ccjax.LimitEvaluator(mesh)`. Then, with control points
    `points (n_vertices, d)` of the base mesh and equal-length arrays `chart` (int Ptex chart indices),
    `u`, `v` (in `[0, 1]`):

    - `ev(points, chart, u, v)` -> positions `(n, d)`;
    - `ev.evaluate(points, chart, u, v, derivatives=1)` -> `LimitFirstDerivatives(position, du, dv)`;
      `derivatives=2` -> `LimitSecondDerivatives(position, du, dv, duu, duv, dvv)`; `derivatives=0` ->
      `LimitPosition(position)`;
    - `ev.normals(points, chart, u, v)` -> unit normals `(n, 3)` (`du x dv`, normalised).

    Charts follow OpenSubdiv's Ptex convention (`Far::PtexIndices`, `mesh.ptex_faces()`): one chart per
    quad, `u` along corner 0 -> 1 and `v` along corner 0 -> 3; one chart per corner `j` of any other face,
    the child quad `(corner j, midpoint of edge j, centre, midpoint of edge j - 1)` of the first
    refinement, `u` from corner `j` toward the midpoint of edge `j`, `v` toward the midpoint of edge `j - 1`
    (as `Bfr::Parameterization`'s normalised sub-face coordinates). On an all-quad mesh chart = face.

    Everything is an equinox Module whose tables are pytree leaves (its only static field is a bool): it works
    under `jit`, `vmap`, `grad`, `jvp`, `jacfwd`, and evaluators of equal topology share compiled code.
    Outputs are linear in `points` and piecewise polynomial in `(u, v)`, differentiable in both (no NaN at
    `u = v = 0` or on seams; cell and level selection carry no gradient).

    Accuracy: regular patches are the bicubic B-spline (exact); extraordinary patches use tabulated
    powers of the local subdivision matrix (`stam`), exact except inside a square of relative size
    `<= 1e-10` at the extraordinary vertex, where values interpolate the exact limit point (the value at
    the vertex is the limit point, the normal there the exact limit normal). Measured in float64: dyadic
    points agree with the limit stencils of the refined vertices to ~1e-15 of the bounding box on all of
    OpenSubdiv's test shapes tried (valences 3 to 64, boundaries, non-quads). Float32 keeps the same
    relative precision near extraordinary vertices (sub-patches are stored as scaled offsets).

    Cost: `jacfwd` with respect to the control points pushes one tangent control table per direction
    (memory `n_directions x n_grids x 17 x d`); prefer `jvp`/`vjp`/`grad`, or `jacrev` for few outputs.

    Bad input (concrete, outside `jit`): chart indices out of range, `u`/`v` outside `[0, 1]` or not finite,
    unequal lengths, points on a hole face (`mesh.holes`, or faces that `boundary="none"` drops) raise
    `InputError`. Inside `jit` (traced input) `u, v` are clamped to `[0, 1]` and chart indices to
    `[0, n_charts - 1]` (documented clamping, derivative 1 at the ends); a point on a hole face raises
    through `equinox.error_if` at run time.

    Not supported (raise `NotImplementedError` at construction, naming the elements): creases and sharp
    corners (semi-sharp or infinite), and charts that no refinement level tiles with exact patches (interior
    vertices with two faces).
    """

    t0_op: StencilOperator
    ev_configs: tuple[Int[Array, "p w"], ...]
    ev_tables: tuple[Float[Array, "r w"], ...]
    ev_perms: tuple[Int[Array, "p 17"], ...]
    regular_rows: Int[Array, "n_regular 16"]  # rows of T0 holding regular patches' control points
    patch_base: Int[Array, " n_patches"]  # first control grid of each patch
    patch_levels: Int[Array, " n_patches"]  # n_max of extraordinary patches, 0 for regular ones
    cell_info: Int[Array, " n_cells"]  # 4 * patch + rotation of the patch frame in the cell
    chart_info: Int[Array, " n_charts"]  # 8 * first cell + log2 of the chart's grid size
    chart_hole: Bool[Array, " n_charts"]  # charts of hole faces (no surface)
    chart_face: Int[Array, " n_charts"]  # base face of each chart (for error messages)
    has_holes: bool = eqx.field(static=True)

    def __init__(self, mesh: Mesh, *, dtype=None):
        """**Arguments:**

        - `mesh`: the control cage (any polygons, boundaries and holes; no creases yet).
        - `dtype`: floating dtype of the device tables (default: JAX's default float).
        """
        dtype = np.dtype(dtype or default_dtype())
        tables = patch_tables(mesh)
        self.t0_op = StencilOperator.from_scipy(tables.t0, dtype=dtype)
        self.ev_configs = tuple(jnp.asarray(c, dtype=jnp.int32) for c in tables.ev_configs)
        self.ev_tables = tuple(jnp.asarray(t.astype(dtype)) for t in tables.ev_tables)
        self.ev_perms = tuple(jnp.asarray(q, dtype=jnp.int32) for q in tables.ev_perms)
        self.regular_rows = jnp.asarray(tables.regular_rows, dtype=jnp.int32)
        self.patch_base = jnp.asarray(tables.patch_base, dtype=jnp.int32)
        self.patch_levels = jnp.asarray(tables.patch_levels, dtype=jnp.int32)
        self.cell_info = jnp.asarray(tables.cell_info, dtype=jnp.int32)
        self.chart_info = jnp.asarray(tables.chart_info, dtype=jnp.int32)
        self.chart_hole = jnp.asarray(tables.chart_hole)
        self.chart_face = jnp.asarray(tables.chart_face, dtype=jnp.int32)
        self.has_holes = bool(tables.chart_hole.any())

    # ------------------------------------------------------------------------------------------ public

    @property
    def n_vertices(self) -> int:
        """Number of control points (vertices of the base mesh)."""
        return self.t0_op.shape[1]

    @property
    def n_charts(self) -> int:
        """Number of Ptex charts (`mesh.n_ptex_faces`)."""
        return self.chart_info.shape[0]

    @property
    def n_patches(self) -> int:
        """Number of patches tiling the charts (regular and extraordinary)."""
        return self.patch_base.shape[0]

    def __call__(self, points: _Points, chart: _Charts, u: _Params, v: _Params) -> Float[Array, "n d"]:
        """Limit positions at `(chart[i], u[i], v[i])`.

        **Arguments:**

        - `points`: `(n_vertices, d)` control points of the base mesh.
        - `chart`: `(n,)` integer Ptex chart indices.
        - `u`, `v`: `(n,)` parameters in `[0, 1]`.

        **Returns:** `(n, d)` positions, of `points`' dtype.
        """
        return self.evaluate(points, chart, u, v, derivatives=0).position

    def evaluate(
        self, points: _Points, chart: _Charts, u: _Params, v: _Params, derivatives: int = 1
    ) -> LimitPosition | LimitFirstDerivatives | LimitSecondDerivatives:
        """Limit positions and partial derivatives with respect to `(u, v)`.

        **Arguments:** `points`, `chart`, `u`, `v` as for `__call__`; `derivatives`: 0, 1 or 2, the highest order.

        **Returns:** `LimitPosition(position)`, `LimitFirstDerivatives(position, du, dv)` or
        `LimitSecondDerivatives(position, du, dv, duu, duv, dvv)`, each field `(n, d)`.
        """
        if derivatives not in (0, 1, 2):
            raise ValueError(f"derivatives must be 0, 1 or 2, got {derivatives!r}")
        points, chart, u, v = self._check(points, chart, u, v)
        return _RESULTS[derivatives](*_evaluate_jit(self, points, chart, u, v, derivatives))

    def normals(self, points: _Points, chart: _Charts, u: _Params, v: _Params) -> Float[Array, "n 3"]:
        """Unit normals `du x dv / |du x dv|` at `(chart[i], u[i], v[i])`.

        **Arguments:** as for `__call__`, with `d = 3`.

        **Returns:** `(n, 3)` unit normals (zero where `du x dv` vanishes).
        """
        _, du, dv = self.evaluate(points, chart, u, v, derivatives=1)
        return safe_normalize(jnp.cross(du, dv))

    def control_table(self, points: _Points) -> Float[Array, "n_grids 17 d"]:
        """Every (sub-)patch as a 17-row grid (see `patch_kernel.patch_sum`), linear in `points`.

        Regular patches first (one each: 16 control points and a zero base point), then `3 n_max + 1`
        per extraordinary patch. This is the per-call precomputation; its cost does not depend on the
        number of points evaluated.

        **Arguments:** `points`, `(n_vertices, d)` control points.

        **Returns:** `(n_grids, 17, d)`.
        """
        t0 = self.t0_op(points)
        d = t0.shape[-1]
        regular = t0[self.regular_rows]
        parts = [jnp.concatenate([regular, jnp.zeros_like(regular[:, :1])], axis=1)]
        for config, table, perm in zip(self.ev_configs, self.ev_tables, self.ev_perms):
            local = t0[config]  # (p, W, d)
            grids = jnp.einsum("rw,pwd->prd", table.astype(t0.dtype), local).reshape(len(config), -1, 17, d)
            grids = jnp.take_along_axis(grids, perm[:, None, :, None], axis=2)
            parts.append(grids.reshape(-1, 17, d))
        return jnp.concatenate(parts, axis=0)

    # ----------------------------------------------------------------------------------------- private

    def _check(self, points, chart, u, v):
        points = jnp.asarray(points)
        n_vertices, n_charts = self.n_vertices, self.n_charts
        if points.ndim != 2 or points.shape[0] != n_vertices:
            raise InputError(f"points must have shape (n_vertices, d) = ({n_vertices}, d), got {points.shape}")
        if not jnp.issubdtype(points.dtype, jnp.floating):
            raise InputError(f"points must be floating point, got {points.dtype}")
        traced = _is_traced(chart, u, v)
        if not traced:
            c = np.asarray(chart)
            uu, vv = np.asarray(u), np.asarray(v)
            if c.ndim != 1 or uu.shape != c.shape or vv.shape != c.shape:
                raise InputError(
                    f"chart, u, v must be 1-D arrays of equal length, got {c.shape}, {uu.shape}, {vv.shape}"
                )
            if c.size and not np.issubdtype(c.dtype, np.integer):
                raise InputError(f"chart must hold integer chart indices, got dtype {c.dtype}")
            bad = np.flatnonzero((c < 0) | (c >= n_charts))
            if bad.size:
                raise InputError(
                    f"chart index out of range [0, {n_charts}) at {bad.size} point(s): "
                    + list_some([f"point {i}: chart {c[i]}" for i in bad])
                )
            if c.size and self.has_holes and not _is_traced(self.chart_hole, self.chart_face):
                holes = np.flatnonzero(np.asarray(self.chart_hole)[c])
                if len(holes):
                    face_of = np.asarray(self.chart_face)
                    raise InputError(
                        f"{len(holes)} point(s) on charts of hole faces (no surface there): "
                        + list_some([f"point {i}: chart {c[i]} (face {face_of[c[i]]})" for i in holes])
                    )
            for name, t in (("u", uu), ("v", vv)):
                bad = np.flatnonzero(~np.isfinite(t) | (t < 0) | (t > 1))
                if bad.size:
                    raise InputError(
                        f"{name} outside [0, 1] at {bad.size} point(s): "
                        + list_some([f"point {i}: {name}={t[i]}" for i in bad])
                    )
        dtype = points.dtype
        chart = jnp.clip(jnp.asarray(chart).astype(jnp.int32), 0, n_charts - 1)
        if self.has_holes and (traced or _is_traced(self.chart_hole)):
            points = eqx.error_if(points, self.chart_hole[chart].any(), "LimitEvaluator: a point lies on a hole face")
        return points, chart, _clamp01(jnp.asarray(u, dtype=dtype)), _clamp01(jnp.asarray(v, dtype=dtype))

    def _evaluate(self, table, chart, u, v, order):
        dtype = table.dtype
        # Cell of the chart's grid and the patch frame.
        info = self.chart_info[chart]
        depth = info & 7
        size = jnp.left_shift(1, depth)
        scale = size.astype(dtype)
        su, sv = u * scale, v * scale
        i = jnp.clip(jnp.floor(jax.lax.stop_gradient(su)).astype(jnp.int32), 0, size - 1)
        j = jnp.clip(jnp.floor(jax.lax.stop_gradient(sv)).astype(jnp.int32), 0, size - 1)
        a = su - i.astype(dtype)
        b = sv - j.astype(dtype)
        cell_info = self.cell_info[jnp.right_shift(info, 3) + i * size + j]
        patch, r = jnp.right_shift(cell_info, 2), cell_info & 3
        rot = jnp.asarray(ROTATIONS, dtype=dtype)[r]  # (n, 6): frame (s, t) from cell (a, b)
        inv = jnp.asarray(INVERSE_ROTATIONS, dtype=dtype)[r]
        s = rot[:, 0] + rot[:, 1] * a + rot[:, 2] * b
        t = rot[:, 3] + rot[:, 4] * a + rot[:, 5] * b

        # Sub-patch of extraordinary patches, chosen in the frame (extraordinary corner at the origin).
        n_max = self.patch_levels[patch]
        m = jax.lax.stop_gradient(jnp.maximum(s, t))
        _, exponent = jnp.frexp(jnp.where(m > 0, m, 1.0))
        level = jnp.where(m > 0, jnp.maximum(1 - exponent, 1), n_max + 1)
        deep = level > n_max
        level = jnp.minimum(level, n_max)
        h = jnp.ldexp(jnp.ones_like(s), -level)
        s_high = jax.lax.stop_gradient(s) >= h
        t_high = jax.lax.stop_gradient(t) >= h
        k = jnp.where(s_high, jnp.where(t_high, 2, 1), 3)
        extraordinary = n_max > 0
        sub = jnp.where(deep, 3 * n_max, 3 * (level - 1) + k - 1)
        sub = jnp.where(extraordinary, sub, 0)
        h = jnp.where(extraordinary, h, 1.0)
        s_shift = jnp.where(extraordinary & ~deep & s_high, 1.0, 0.0)
        t_shift = jnp.where(extraordinary & ~deep & t_high & (k != 1), 1.0, 0.0)
        s_local = s / h - s_shift
        t_local = t / h - t_shift
        # Back to the cell's orientation, in which the control grids are stored: the patch channels are
        # then derivatives in (u, v) directly.
        a_local = inv[:, 0] + inv[:, 1] * s_local + inv[:, 2] * t_local
        b_local = inv[:, 3] + inv[:, 4] * s_local + inv[:, 5] * t_local
        grid = self.patch_base[patch] + sub
        # Materialise the per-point scalars: the fused contractions would otherwise redo the lookups.
        a_local, b_local, grid, h, scale = jax.lax.optimization_barrier((a_local, b_local, grid, h, scale))
        channels = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))[: (1, 3, 6)[order]]
        out = patch_sum(channels, table, grid, a_local, b_local, h, scale)
        return tuple(out[:, c] for c in range(len(channels)))
