"""`LimitEvaluator`: exact evaluation of the Catmull-Clark limit surface at any `(chart, u, v)`, on the device.

The topology work is done once on the host (`patch_tables`: the patches tiling every chart in a quadtree,
the chain of sparse matrices giving the control rows `T0` they use, the irregular sub-patch tables). Per call:

1. `control_rows(points)`: `T0`, linear in `points` (one `StencilOperator`); its cost does not depend on the
   number of points evaluated.
2. Per point `(chart, u, v)`: its leaf in the chart's quadtree (one lookup per tree level; one for charts
   tiled by patches of one size), `(u, v)` in the leaf's cell, for an irregular patch turned into the frame of
   its irregular corner to pick the sub-patch from `n = floor(-log2 max(s, t)) + 1`, and the bicubic B-spline
   of that patch and its derivatives in `(u, v)` directly (`patch_kernel.patch_eval`).
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .._errors import InputError, list_some
from .._inputs import real_array
from .._operators.stencil import StencilOperator, default_dtype
from .._operators.vectors import safe_normalize, to_device
from .._ptex import PtexCharts
from .._topology.mesh import Mesh
from .patch_kernel import patch_eval
from .patch_math import CHANNELS
from .patch_tables import ISOLATION, PatchTables, patch_tables
from .walk import ChartWalk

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
def _evaluate_jit(evaluator: "LimitEvaluator", points, chart, u, v, order: int, convention: str):
    """Compiled once per input shape, so eager calls do not dispatch hundreds of small ops."""
    return evaluator.evaluate_rows(evaluator.control_rows(points), chart, u, v, order, convention)


def _clamp01(x: jax.Array) -> jax.Array:
    """Clamps to [0, 1] with derivative 1 at the ends (`jnp.clip` halves it there)."""
    return jnp.where(x < 0.0, 0.0, jnp.where(x > 1.0, 1.0, x))


def _is_traced(*arrays) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in arrays)


def _concrete_points(points, n_vertices: int):
    """Concrete control points, checked: real numbers, finite, within the range of the dtype JAX gives them."""
    if isinstance(points, jax.Array) or (isinstance(points, np.ndarray) and points.dtype.kind in "fiub"):
        host = np.asarray(points)
    else:
        host = real_array(points, "points", f"(n_vertices, d) = ({n_vertices}, d)")
    if host.dtype.kind != "f":
        return points  # integer or bool points are refused below (not floating point)
    target = np.dtype(jax.dtypes.canonicalize_dtype(host.dtype))
    bad = ~np.isfinite(host)
    if target.itemsize < host.dtype.itemsize:
        bad |= np.abs(np.where(bad, 0.0, host)) > np.finfo(target).max
    if bad.any():
        rows = np.flatnonzero(bad.reshape(len(host), -1).any(axis=1)) if host.ndim else np.zeros(1, int)
        raise InputError(f"points: {len(rows)} control point(s) NaN, Inf or beyond the range of {target}: rows "
                         + list_some(rows))
    return points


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

    Every cage `ccjax.refine` accepts is evaluated exactly: any polygons, boundaries in every mode, holes,
    semi-sharp and infinitely sharp creases and corners, darts, Chaikin creasing, `triangle_rule="smooth"`,
    interior vertices of valence 2.

    Charts follow OpenSubdiv's Ptex convention (`Far::PtexIndices`, `mesh.ptex_faces()`): one chart per
    quad, `u` along corner 0 -> 1 and `v` along corner 0 -> 3; one chart per corner `j` of any other face,
    the child quad `(corner j, midpoint of edge j, centre, midpoint of edge j - 1)` of the first
    refinement, `u` from corner `j` toward the midpoint of edge `j`, `v` toward the midpoint of edge `j - 1`
    (as `Bfr::Parameterization`'s normalised sub-face coordinates). On an all-quad mesh chart = face.

    **Derivative convention.** Derivatives are with respect to the chart's own `(u, v)` in `[0, 1]^2`. On the
    charts of non-quad faces OpenSubdiv's patch evaluation (`Far::PatchTable`, `Bfr::Surface`) parameterises
    the sub-face as a quadrant of half size, so its first derivatives there are exactly 2x ours and its second
    derivatives 4x (positions agree); `evaluate(..., convention="opensubdiv")` returns those.

    Everything is an equinox Module whose tables are pytree leaves (its static fields are small ints): it
    works under `jit`, `vmap`, `grad`, `jvp`, `jacfwd`, and evaluators of equal topology share compiled code.
    Outputs are linear in `points` and piecewise polynomial in `(u, v)`, differentiable in both (no NaN at
    `u = v = 0` or on seams; cell and level selection carry no gradient).

    Accuracy: regular patches are bicubic B-splines (exact, phantom points beyond boundaries and
    infinitely sharp edges); semi-sharp features are refined until their sharpness has decayed (at most 10
    levels, only along them); patches with one irregular corner use tabulated powers of its local subdivision
    matrix (`stam`), exact except inside a square of relative size `<= 1e-10` at the irregular vertex, where
    values interpolate the exact limit point (the value at the vertex is the limit point, the normal there
    the exact limit normal where the surface has a tangent plane). Measured in float64: dyadic points agree
    with the limit masks of the refined vertices (an independent route: `ccjax.limit_operator`) to ~1e-15 of
    the bounding box on all of OpenSubdiv's test shapes that refinement accepts. Float32 keeps the same
    relative precision near irregular vertices (sub-patches are stored as scaled offsets).

    Cost: `isolation` (default 2) extra levels of refinement around irregular patches leave most of the surface
    to regular patches (16 rows per point) and few points to irregular ones (`W` rows and a table per point);
    `isolation=0` builds faster and holds fewer rows. Isolation stops early at a level whose refinement could
    pass 2^20 faces (dense irregular corners: every chart of a triangle mesh; on `icosphere(5)` the build went
    from 23.4 s to 10.1 s and positions with first derivatives from 3.31 to 3.13 M points/s). `jacfwd` with respect to the control points pushes one
    tangent `T0` per direction; prefer `jvp`/`vjp`/`grad`, or `jacrev` for few outputs.

    Bad input (concrete, outside `jit`): chart indices out of range, `u`/`v` outside `[0, 1]` or not finite,
    unequal lengths, points on a hole face (`mesh.holes`, or faces that `boundary="none"` drops) raise
    `InputError`. Inside `jit` (traced input) `u, v` are clamped to `[0, 1]` and chart indices to
    `[0, n_charts - 1]` (documented clamping, derivative 1 at the ends); a point on a hole face raises
    through `equinox.error_if` at run time.
    """

    t0_op: StencilOperator
    regular_rows: Int[Array, "n_regular 16"]  # rows of T0 of each regular patch, in its cell's orientation
    regular_sides: Int[Array, " n_regular"]  # bits 0-3: missing left, right, bottom, top side
    group_rows: tuple[Int[Array, "p w"], ...]  # rows of T0 of each irregular patch's configuration
    group_tables: tuple[Float[Array, "n_slices 17 w"], ...]  # sub-patch tables of each group
    patch_info: Int[Array, " n_patches"]  # 64 * first table slice + n_max of irregular patches, 0 for regular
    node_info: Int[Array, " n_nodes"]  # 32 * first entry + log2 of the node's grid size
    entries: Int[Array, " n_entries"]  # leaf 32 patch + 8 extra + 2 rotation, or child node 2 node + 1
    chart_hole: Bool[Array, " n_charts"]  # charts of hole faces (no surface)
    chart_face: Int[Array, " n_charts"]  # base face of each chart (for error messages)
    chart_subface: Bool[Array, " n_charts"]  # charts of non-quad faces (OpenSubdiv's derivative convention)
    walk: ChartWalk  # level-1 quads, for walking points across chart seams (`project`)
    has_holes: bool = eqx.field(static=True)
    nested: bool = eqx.field(static=True)
    phantoms: bool = eqx.field(static=True)

    def __init__(self, mesh: Mesh, *, dtype=None, isolation: int = ISOLATION, tables: PatchTables | None = None):
        """**Arguments:**

        - `mesh`: the control cage (anything `ccjax.refine` accepts).
        - `dtype`: floating dtype of the device tables (default: JAX's default float).
        - `isolation`: extra levels of refinement around irregular patches (speed against memory).
        - `tables`: `patch_tables(mesh, isolation)` where the caller has built them already (the host twin
          `limit_stencils` reads the same tables); built here otherwise.
        """
        dtype = np.dtype(dtype or default_dtype())
        tables = patch_tables(mesh, isolation) if tables is None else tables
        forward = list(tables.t0_forward)
        self.t0_op = StencilOperator.from_factors(forward, [m.T for m in reversed(forward)], dtype=dtype)
        self.regular_rows = to_device(tables.regular_rows, np.int32)
        self.regular_sides = to_device(tables.regular_sides, np.int32)
        self.group_rows = tuple(to_device(g.rows, np.int32) for g in tables.groups)
        self.group_tables = tuple(to_device(g.tables, dtype) for g in tables.groups)
        info = [np.zeros(tables.n_regular, np.int64)] + [64 * g.slice_base + g.n_max for g in tables.groups]
        self.patch_info = to_device(np.concatenate(info), np.int32)
        self.node_info = to_device(tables.node_info, np.int32)
        self.entries = to_device(tables.entries, np.int32)
        self.chart_hole = to_device(tables.chart_hole)
        self.chart_face = to_device(tables.chart_face, np.int32)
        self.chart_subface = to_device(mesh.face_sizes[tables.chart_face] != 4)
        self.walk = ChartWalk(PtexCharts(mesh).walk_tables(blocked_charts=tables.chart_hole), dtype)
        self.has_holes = bool(tables.chart_hole.any())
        self.nested = bool(tables.nested)
        self.phantoms = bool(tables.regular_sides.any())

    # ------------------------------------------------------------------------------------------ public

    @property
    def n_vertices(self) -> int:
        """Number of control points (vertices of the base mesh)."""
        return self.t0_op.shape[1]

    @property
    def n_charts(self) -> int:
        """Number of Ptex charts (`mesh.n_ptex_faces`)."""
        return self.chart_face.shape[0]

    @property
    def n_patches(self) -> int:
        """Number of patches tiling the charts (regular and irregular)."""
        return self.patch_info.shape[0]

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
        self, points: _Points, chart: _Charts, u: _Params, v: _Params, derivatives: int = 1, *,
        convention: str = "ccjax",
    ) -> LimitPosition | LimitFirstDerivatives | LimitSecondDerivatives:
        """Limit positions and partial derivatives with respect to `(u, v)`.

        **Arguments:** `points`, `chart`, `u`, `v` as for `__call__`; `derivatives`: 0, 1 or 2, the highest order;
        `convention`: `"ccjax"` (derivatives in the chart's `(u, v)`) or `"opensubdiv"` (on charts of non-quad
        faces, first derivatives 2x and second derivatives 4x, as OpenSubdiv's patch evaluation).

        **Returns:** `LimitPosition(position)`, `LimitFirstDerivatives(position, du, dv)` or
        `LimitSecondDerivatives(position, du, dv, duu, duv, dvv)`, each field `(n, d)`.
        """
        if isinstance(derivatives, (bool, np.bool_)) or not isinstance(derivatives, (int, np.integer)) or (
            derivatives not in (0, 1, 2)
        ):
            raise InputError(f"derivatives must be 0, 1 or 2, got {derivatives!r}")
        derivatives = int(derivatives)
        if convention not in ("ccjax", "opensubdiv"):
            raise ValueError(f"convention must be 'ccjax' or 'opensubdiv', got {convention!r}")
        points, chart, u, v = self._check(points, chart, u, v)
        if chart.shape[0] == 0:  # no query points (static): nothing to gather, and empty gathers upset XLA
            empty = jnp.zeros((0,) + points.shape[1:], jnp.result_type(points.dtype, u.dtype))
            return _RESULTS[derivatives](*[empty] * (1, 3, 6)[derivatives])
        return _RESULTS[derivatives](*_evaluate_jit(self, points, chart, u, v, derivatives, convention))

    def normals(self, points: _Points, chart: _Charts, u: _Params, v: _Params) -> Float[Array, "n 3"]:
        """Unit normals `du x dv / |du x dv|` at `(chart[i], u[i], v[i])`.

        **Arguments:** as for `__call__`, with `d = 3`.

        **Returns:** `(n, 3)` unit normals (zero where `du x dv` vanishes).
        """
        _, du, dv = self.evaluate(points, chart, u, v, derivatives=1)
        return safe_normalize(jnp.cross(du, dv))

    def control_rows(self, points: _Points) -> Float[Array, "n_rows d"]:
        """`T0`: the control rows every patch reads (refined vertices of every level used), linear in `points`.

        This is the per-call precomputation; its cost does not depend on the number of points evaluated.

        **Arguments:** `points`, `(n_vertices, d)` control points.

        **Returns:** `(n_rows, d)`.
        """
        return self.t0_op(points)

    def evaluate_rows(
        self, rows: Float[Array, "n_rows d"], chart: Int[Array, " n"], u: Float[Array, " n"], v: Float[Array, " n"],
        order: int, convention: str = "ccjax",
    ) -> tuple[Float[Array, "n d"], ...]:
        """Positions and derivatives up to `order` from control rows `rows = control_rows(points)`, without input
        checks (for use inside `jit` by other layers; `chart`, `u`, `v` must be in range).

        **Returns:** a tuple of `(n, d)` arrays: position, then `du, dv`, then `duu, duv, dvv`.
        """
        channels = CHANNELS[: (1, 3, 6)[order]]
        patch, rot, a, b, cells = self._locate(chart, u, v)
        # Materialise the per-point scalars: the fused contractions would otherwise redo the lookups.
        patch, rot, a, b, cells = jax.lax.optimization_barrier((patch, rot, a, b, cells))
        out = patch_eval(channels, rows, self.regular_rows, self.regular_sides, self.patch_info,
                         tuple(zip(self.group_rows, self.group_tables)), patch, rot, a, b, cells,
                         phantoms=self.phantoms)
        results = [out[:, k] for k in range(len(channels))]
        if convention == "opensubdiv" and order > 0:
            scale = jnp.where(self.chart_subface[chart], 2.0, 1.0).astype(rows.dtype)[:, None]
            results = [r if k == 0 else r * (scale if k < 3 else scale * scale) for k, r in enumerate(results)]
        return tuple(results)

    # ----------------------------------------------------------------------------------------- private

    def _check(self, points, chart, u, v):
        n_vertices, n_charts = self.n_vertices, self.n_charts
        if not _is_traced(points):
            points = _concrete_points(points, n_vertices)
        points = jnp.asarray(points)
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

    def _locate(self, chart, u, v):
        """The leaf of each point in its chart's quadtree: `(patch, rot, a, b, cells)` (see `stencils.locate`)."""
        dtype = u.dtype
        uu, vv = jax.lax.stop_gradient(u), jax.lax.stop_gradient(v)

        def step(state):
            node, depth, i0, j0, entry, open_ = state
            info = self.node_info[node]
            k, first = info & 31, jnp.right_shift(info, 5)
            size = jnp.left_shift(1, k)
            i = jnp.clip(jnp.floor(jnp.ldexp(uu, depth + k)).astype(jnp.int32) - i0 * size, 0, size - 1)
            j = jnp.clip(jnp.floor(jnp.ldexp(vv, depth + k)).astype(jnp.int32) - j0 * size, 0, size - 1)
            e = self.entries[first + i * size + j]
            entry = jnp.where(open_, e, entry)
            i0 = jnp.where(open_, i0 * size + i, i0)
            j0 = jnp.where(open_, j0 * size + j, j0)
            depth = jnp.where(open_, depth + k, depth)
            inner = open_ & ((e & 1) == 1)
            return jnp.where(inner, jnp.right_shift(e, 1), node), depth, i0, j0, entry, inner

        zero = jnp.zeros_like(chart)
        state = step((chart, zero, zero, zero, zero, jnp.ones(chart.shape, bool)))
        if self.nested:
            state = jax.lax.while_loop(lambda s: s[5].any(), step, state)
        _, depth, i0, j0, entry, _ = state
        extra = jnp.right_shift(entry, 3) & 3  # the leaf spans 2^extra entries along each side
        depth = depth - extra
        i0, j0 = jnp.right_shift(i0, extra), jnp.right_shift(j0, extra)
        cells = jnp.ldexp(jnp.ones_like(u), depth)
        a = u * cells - i0.astype(dtype)
        b = v * cells - j0.astype(dtype)
        return jnp.right_shift(entry, 5), jnp.right_shift(entry, 1) & 3, a, b, cells
