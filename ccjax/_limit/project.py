"""`project`: closest points on the limit surface, batched and jit-compatible, differentiable by implicit
differentiation.

Method, per query `q` (all queries at once):

1. Seed: the limit surface is evaluated at `seeds_per_side^2` sites of every chart (cell centres of a regular
   grid) and each query starts at its nearest site (a KD-tree on the host, `jax.pure_callback`); or at `init`.
2. Projected Newton on the exact surface: the gradient `g = (S_u . r, S_v . r)` and Hessian
   `H = [S_i . S_j + S_ij . r]` of `|S(chart, u, v) - q|^2 / 2` (`r = S - q`), Levenberg-Marquardt damping,
   steps accepted only where they bring the point closer. Points leaving their chart walk into the next one
   (`walk.ChartWalk`); at a boundary, the side of a hole or an infinitely sharp crease (where the surface has a
   kink) they stop on the side, and a coordinate on a side the gradient pushes across is held fixed (an
   active bound). Points held at a crease then restart on the other side of it for a second round, and each
   keeps the closer of its two answers: the foot point may be on the crease curve itself or beyond it.
3. Implicit differentiation (`jax.custom_jvp`, a tangent linear in the control points and the queries, so it
   transposes for reverse mode): at the solution `F = (S_u . r, S_v . r) = 0` on the free coordinates, so
   `d(u, v) = -J^-1 dF` with `J = dF / d(u, v)`, `d foot = S_u du + S_v dv + S(d points)` and
   `d distance = n . (d foot - d q)`, `n = r / |r|`. No derivative flows through the iterations.

Accuracy: Newton converges quadratically to the exact foot point of the limit surface (to rounding, ~1e-15 of
the size in float64, ~1e-7 in float32) when the seed lies in its basin. A query whose closest point is not
unique (equidistant from two sheets, the centre of a sphere) gets one of them, and its derivatives are those
of that branch; at a query on the surface the distance is 0 and its derivative there is taken as 0.

The search is local: each query keeps the best of its `starts` Newton runs. Where the distance has several
basins close together it can end in a local minimum. Measured in float64 (queries at 1% of the diagonal from
the surface, a derivative-free search as the reference): none of 256 on Spot, `catmark_cubes_infsharp` and
`catmark_cubes_semisharp`; 7 of 256 on `catmark_car` (thin parts, creases of sharpness 6-8), 3 with
`starts=4`.
"""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int
from scipy.spatial import cKDTree

from .._errors import InputError
from .._inputs import check_integer
from .._operators.vectors import safe_normalize
from .evaluator import LimitEvaluator

__all__ = ["Projection", "project", "project_with_tangents"]


class Projection(NamedTuple):
    """`project(...)`: the foot points of the queries on the limit surface.

    **Attributes:** `chart: Int[Array, "n"]`, `u`, `v`: `Float[Array, "n"]` (the foot points' parameters);
    `foot_points: Float[Array, "n 3"]`; `distance: Float[Array, "n"]`.
    """

    chart: Int[Array, " n"]
    u: Float[Array, " n"]
    v: Float[Array, " n"]
    foot_points: Float[Array, "n 3"]
    distance: Float[Array, " n"]


def project(
    ev: LimitEvaluator,
    points: Float[ArrayLike, "n_vertices 3"],
    queries: Float[ArrayLike, "n 3"],
    *,
    init: tuple[Int[ArrayLike, " n"], Float[ArrayLike, " n"], Float[ArrayLike, " n"]] | None = None,
    steps: int = 16,
    seeds_per_side: int = 4,
    starts: int | None = None,
) -> Projection:
    """Closest points of `queries` on the limit surface of `points` (see the module docstring for the method).

    **Arguments:**

    - `ev`: the `LimitEvaluator` of the cage.
    - `points`: `(n_vertices, 3)` control points.
    - `queries`: `(n, 3)` points to project.
    - `init`: optional starting parameters `(chart (n,), u (n,), v (n,))` instead of the KD-tree seeds (e.g.
      the previous foot points of an iteration).
    - `steps`: the most Newton steps per round (points stop when their step falls below ~1e-7 in float32,
      1e-13 in float64); every count runs the same compiled program.
    - `seeds_per_side`: seed sites per chart side (static): `seeds_per_side^2` per chart.
    - `starts`: Newton runs per query from its `starts` nearest sites, the closest answer kept (static). The
      distance has local minima where sheets come close and inside the solid near a sharp edge (one on each
      face): the default (`None`) is 2 on cages with infinitely sharp creases, where a single start is caught
      in such minima, and 1 elsewhere; more starts cost proportionally more.

    **Returns:** a `Projection(chart, u, v, foot_points, distance)`. Works under `jit` and `vmap`; `jvp`, `vjp`,
    `grad` of `foot_points` and `distance` (and `u`, `v`) with respect to `points` and `queries` are exact
    (implicit differentiation).

    !!! Example
        ```python
        ev = ccjax.LimitEvaluator(mesh)
        chart, u, v, foot, distance = ccjax.project(ev, points, queries)
        ```
    """
    return project_with_tangents(ev, points, queries, init=init, steps=steps, seeds_per_side=seeds_per_side,
                                 starts=starts)[0]


def project_with_tangents(
    ev: LimitEvaluator,
    points: Float[ArrayLike, "n_vertices 3"],
    queries: Float[ArrayLike, "n 3"],
    *,
    init: tuple[Int[ArrayLike, " n"], Float[ArrayLike, " n"], Float[ArrayLike, " n"]] | None = None,
    steps: int = 16,
    seeds_per_side: int = 4,
    starts: int | None = None,
) -> tuple[Projection, Float[Array, "n 3"], Float[Array, "n 3"]]:
    """`project`, and the surface's tangents `du`, `dv` `(n, 3)` at the foot points (from the evaluation that
    found them; no derivatives flow through the tangents). Arguments as `project`'s; with `init` and
    `steps=0` it evaluates the surface at `init` (position and tangents), in the same compiled program as the
    projections from `init`.

    **Returns:** `(Projection, du, dv)`.
    """
    points = jnp.asarray(points)
    queries = jnp.asarray(queries, dtype=points.dtype)
    if points.ndim != 2 or points.shape != (ev.n_vertices, 3):
        raise InputError(f"points must have shape (n_vertices, 3) = ({ev.n_vertices}, 3), got {points.shape}")
    if queries.ndim != 2 or queries.shape[1] != 3:
        raise InputError(f"queries must have shape (n, 3), got {queries.shape}")
    if not isinstance(queries, jax.core.Tracer) and not np.isfinite(np.asarray(queries)).all():
        bad = np.flatnonzero(~np.isfinite(np.asarray(queries)).all(axis=1))
        raise InputError(f"queries must be finite; row(s) {bad[:5].tolist()} are not")
    if starts is None:
        starts = 2 if ev.walk.creased else 1
    steps = check_integer(steps, "steps", 0, integral_floats=True)
    return _project(ev, points, queries, init, np.int32(steps), int(seeds_per_side), int(starts))


@functools.partial(jax.jit, static_argnums=(5, 6))
def _project(ev: LimitEvaluator, points, queries, init, steps, seeds_per_side: int, starts: int):
    """`project` after its checks, as one compiled program (eager calls would dispatch, and for the loops'
    fresh closures recompile, op by op). `steps` is an int32 scalar: other step counts reuse the program."""
    fixed_points, fixed_queries = jax.lax.stop_gradient(points), jax.lax.stop_gradient(queries)
    rows = ev.control_rows(fixed_points)
    n = queries.shape[0]
    if init is None:
        chart, uv = _seeds(ev, rows, fixed_queries, seeds_per_side, starts)
        targets = jnp.repeat(fixed_queries, starts, axis=0)
    else:
        chart = jnp.clip(jnp.asarray(init[0]).astype(jnp.int32), 0, ev.n_charts - 1)
        uv = jnp.clip(jnp.stack([jnp.asarray(init[1]), jnp.asarray(init[2])], axis=1).astype(points.dtype), 0.0, 1.0)
        targets, starts = fixed_queries, 1
    chart, uv, active, geometry = _solve(ev, rows, targets, chart, uv, steps)
    if starts > 1:
        distance2 = jnp.sum((geometry[0] - targets) ** 2, axis=1).reshape(n, starts)
        best = jnp.arange(n) * starts + jnp.argmin(distance2, axis=1)
        chart, uv, active = chart[best], uv[best], active[best]
        geometry = tuple(x[best] for x in geometry)
    u, v, foot, distance = _attach(ev, points, queries, chart, uv[:, 0], uv[:, 1], active, geometry)
    return Projection(chart, u, v, foot, distance), geometry[1], geometry[2]


# ------------------------------------------------------------------------------------------------ seeds


def _sites(n_charts: int, per_side: int, dtype):
    g = (np.arange(per_side) + 0.5) / per_side
    uu, vv = np.meshgrid(g, g, indexing="ij")
    chart = np.repeat(np.arange(n_charts), per_side * per_side)
    u = np.tile(uu.ravel(), n_charts)
    v = np.tile(vv.ravel(), n_charts)
    return jnp.asarray(chart, jnp.int32), jnp.asarray(u, dtype), jnp.asarray(v, dtype)


def _nearest(sites, queries, k):
    """Host: the `k` nearest sites of each query (scipy KD-tree), `(n, k)`."""
    sites, queries = np.asarray(sites, np.float64), np.asarray(queries, np.float64)
    _, index = cKDTree(sites).query(queries, k=k, workers=-1)
    return index.reshape(len(queries), k).astype(np.int32)


def _seeds(ev, rows, queries, per_side, starts):
    """`(chart (n starts,), uv (n starts, 2))`: the `starts` nearest sites of each query, query after query."""
    chart, u, v = _sites(ev.n_charts, per_side, rows.dtype)
    position = ev.evaluate_rows(rows, chart, u, v, 0)[0]
    # No surface on hole charts: their sites are moved far away.
    position = jnp.where(ev.chart_hole[chart][:, None], 1e30, position)
    index = jax.pure_callback(
        functools.partial(_nearest, k=starts), jax.ShapeDtypeStruct((queries.shape[0], starts), jnp.int32),
        position, queries, vmap_method="sequential",
    ).reshape(-1)
    return chart[index], jnp.stack([u[index], v[index]], axis=1)


# ------------------------------------------------------------------------------------------------ Newton


def _geometry(ev, rows, chart, uv):
    return ev.evaluate_rows(rows, chart, uv[:, 0], uv[:, 1], 2)


def _active(ev, chart, uv, g, cross_creases):
    """`(n, 2)` bool: coordinates held on a side that may not be crossed, the gradient pushing across it."""
    blocked = ev.walk.blocked(chart, uv, cross_creases=cross_creases)  # (n, 4): -u, +u, -v, +v
    active_u = (blocked[:, 0] & (g[:, 0] > 0)) | (blocked[:, 1] & (g[:, 0] < 0))
    active_v = (blocked[:, 2] & (g[:, 1] > 0)) | (blocked[:, 3] & (g[:, 1] < 0))
    return jnp.stack([active_u, active_v], axis=1)


def _system(geometry, queries):
    """Gradient `(n, 2)` and Hessian `(n, 2, 2)` of `|S - q|^2 / 2`, and the squared distance."""
    position, su, sv, suu, suv, svv = geometry
    r = position - queries
    g = jnp.stack([jnp.sum(su * r, axis=1), jnp.sum(sv * r, axis=1)], axis=1)
    h00 = jnp.sum(su * su, axis=1) + jnp.sum(suu * r, axis=1)
    h01 = jnp.sum(su * sv, axis=1) + jnp.sum(suv * r, axis=1)
    h11 = jnp.sum(sv * sv, axis=1) + jnp.sum(svv * r, axis=1)
    hess = jnp.stack([jnp.stack([h00, h01], axis=1), jnp.stack([h01, h11], axis=1)], axis=1)
    return g, hess, jnp.sum(r * r, axis=1)


def _reduced_solve(hess, rhs, active):
    """Solves `hess x = rhs` on the free coordinates (`active` ones are 0); 2x2, guarded against singularity."""
    free = ~active
    a = jnp.where(free[:, 0], hess[:, 0, 0], 1.0)
    d = jnp.where(free[:, 1], hess[:, 1, 1], 1.0)
    b = jnp.where(free[:, 0] & free[:, 1], hess[:, 0, 1], 0.0)
    r0 = jnp.where(free[:, 0], rhs[:, 0], 0.0)
    r1 = jnp.where(free[:, 1], rhs[:, 1], 0.0)
    det = a * d - b * b
    tiny = jnp.finfo(hess.dtype).tiny ** 0.5
    det = jnp.where(jnp.abs(det) > tiny, det, jnp.where(det < 0, -tiny, tiny))
    return jnp.stack([(d * r0 - b * r1) / det, (a * r1 - b * r0) / det], axis=1)


def _solve(ev, rows, queries, chart, uv, steps):
    """Projected Levenberg-Marquardt-Newton steps until every point has converged (at most `steps`, an int32
    scalar, possibly traced), in one loop whose first pass evaluates the surface at the starts (so the compiled
    program holds one evaluation of the surface). On a cage with infinitely sharp creases a second round
    follows: points held on a crease restart just across it, and each keeps the closer of its two answers
    (cages without such creases compile without that machinery). With `steps == 0` the answer is the start.

    **Returns:** `(chart, uv, active, geometry)`.
    """
    n = queries.shape[0]
    dtype = rows.dtype
    tolerance = 1e-13 if dtype == jnp.float64 else 3e-7  # step in (u, v) below which a point has converged
    eps = jnp.finfo(dtype).eps
    creased = ev.walk.creased
    rounds = jnp.where(steps > 0, 2, 1) if creased else 1
    geometry = tuple(jnp.zeros((n, rows.shape[1]), dtype) for _ in range(6))
    g, hess, f = jnp.zeros((n, 2), dtype), jnp.zeros((n, 2, 2), dtype), jnp.full(n, jnp.inf, dtype)
    active = jnp.zeros((n, 2), bool)
    mu = jnp.full(n, 1e-3, dtype)
    done = jnp.zeros(n, bool)
    # The first round's answer, and which points restarted (creased cages only).
    first = (chart, uv, active, geometry, f, done) if creased else ()

    def step(state):
        i, round_, chart, uv, active, geometry, g, hess, f, mu, done, first = state
        start = i < 0  # the first pass only evaluates the surface at the starts
        scale = jnp.stack([hess[:, 0, 0], hess[:, 1, 1]], axis=1)
        damped = hess + (mu[:, None] * jnp.maximum(jnp.abs(scale), 1e-30))[:, :, None] * jnp.eye(2, dtype=dtype)[None]
        delta = -_reduced_solve(damped, g, active)
        delta = delta * jnp.minimum(1.0, 0.5 / jnp.maximum(jnp.abs(delta).max(axis=1), 1e-30))[:, None]
        delta = jnp.where(done[:, None] | start, 0.0, delta)
        if creased:
            # At the end of the first round, points held on a crease are pushed across it instead.
            switch = ~start & (round_ + 1 < rounds) & (done.all() | (i >= steps))
            restart = switch & _at_crease(ev, chart, uv, active)
            push = jnp.where(active, jnp.where(uv > 0.5, 1e-6, -1e-6), 0.0)
            delta = jnp.where(switch, jnp.where(restart[:, None], push, 0.0), delta)
        else:
            switch, restart = False, jnp.zeros(n, bool)
        new_chart, new_uv = ev.walk.walk(chart, uv + delta, cross_creases=switch)
        new_geometry = _geometry(ev, rows, new_chart, new_uv)
        new_g, new_hess, new_f = _system(new_geometry, queries)
        # Within rounding of f (float32 resolves |S - q|^2 only to ~sqrt(eps) in (u, v)) the gradient decides.
        level = (new_f < f) | ((new_f <= f * (1 + 16 * eps)) & (_norm2(new_g) < _norm2(g)))
        better = (level & ~done) | restart | start
        keep = lambda new, old: jnp.where(better.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)
        converged = better & ~start & (jnp.abs(delta).max(axis=1) < tolerance)
        mu = jnp.where(start, mu, jnp.where(better, jnp.maximum(mu * 0.2, 1e-12), jnp.minimum(mu * 5.0, 1e12)))
        stalled = mu >= 1e12
        mu = jnp.where(restart, 1e-3, mu)
        done = jnp.where(switch, done & ~restart, done | converged | stalled)
        if creased:
            first = jax.tree.map(lambda a, b: jnp.where(switch, a, b), (chart, uv, active, geometry, f, restart), first)
        chart, uv, g = keep(new_chart, chart), keep(new_uv, uv), keep(new_g, g)
        active = _active(ev, chart, uv, g, False)
        state = (chart, uv, active, tuple(keep(a, b) for a, b in zip(new_geometry, geometry)), g,
                 keep(new_hess, hess), keep(new_f, f), mu, done, first)
        return (i + 1, round_ + jnp.asarray(switch, jnp.int32)) + state

    def more(state):
        i, round_, done = state[0], state[1], state[10]
        return (i < 0) | ((round_ < rounds) & ~((round_ == rounds - 1) & (done.all() | (i >= rounds * steps))))

    state = (jnp.int32(-1), jnp.int32(0), chart, uv, active, geometry, g, hess, f, mu, done, first)
    state = jax.lax.while_loop(more, step, state)
    chart, uv, active, geometry = state[2:6]
    if creased:
        f = state[8]
        chart1, uv1, active1, geometry1, f1, restarted = state[11]
        second = ~restarted | (f < f1)
        pick = lambda a, b: jnp.where(second.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)
        chart, uv, active = pick(chart, chart1), pick(uv, uv1), pick(active, active1)
        geometry = tuple(pick(a, b) for a, b in zip(geometry, geometry1))
    return chart, uv, active, geometry


def _norm2(g):
    return jnp.sum(g * g, axis=1)


def _at_crease(ev, chart, uv, active):
    """Points held on a side that is a crease (crossable when creases are)."""
    hard = ev.walk.blocked(chart, uv, cross_creases=True)
    soft = ev.walk.blocked(chart, uv, cross_creases=False)
    crease = soft & ~hard  # (n, 4)
    on_u = active[:, 0] & (crease[:, 0] | crease[:, 1])
    on_v = active[:, 1] & (crease[:, 2] | crease[:, 3])
    return on_u | on_v


# ----------------------------------------------------------------------------------- implicit derivatives


@jax.custom_jvp
def _attach(ev, points, queries, chart, u, v, active, geometry):
    """`(u, v, foot, distance)` at the solution `(chart, u, v)` (where `geometry`, the surface and its derivatives
    up to order 2, was evaluated), with derivatives by the implicit function theorem."""
    foot = geometry[0]
    return u, v, foot, jnp.linalg.norm(foot - queries, axis=1)


@_attach.defjvp
def _attach_jvp(primals, tangents):
    ev, points, queries, chart, u, v, active, geometry = primals
    _, d_points, d_queries = tangents[:3]
    position, su, sv = geometry[:3]
    g, hess, _ = _system(geometry, queries)
    r = position - queries
    # Linear in (d_points, d_queries): the surface of the tangent control points at fixed parameters.
    d_position, d_su, d_sv = ev.evaluate_rows(ev.control_rows(d_points), chart, u, v, 1)
    moved = d_position - d_queries
    d_f = jnp.stack([jnp.sum(d_su * r, axis=1) + jnp.sum(su * moved, axis=1),
                     jnp.sum(d_sv * r, axis=1) + jnp.sum(sv * moved, axis=1)], axis=1)
    d_uv = -_reduced_solve(hess, d_f, active)
    d_foot = su * d_uv[:, :1] + sv * d_uv[:, 1:] + d_position
    normal = safe_normalize(r)
    d_distance = jnp.sum(normal * (d_foot - d_queries), axis=1)
    out = (u, v, position, jnp.linalg.norm(r, axis=1))
    return out, (d_uv[:, 0], d_uv[:, 1], d_foot, d_distance)
