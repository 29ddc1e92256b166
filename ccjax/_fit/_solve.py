"""`fit_cage`: fit a control cage's Catmull-Clark limit surface to target points.

Two methods share the set-up (normalisation, correspondences, regularisation, robust weights, stopping rules):

- `"lifted"` (Cashman & Fitzgibbon, TPAMI 2013; Taylor et al., CVPR 2014): the cage `P` and every target's
  surface coordinates `(u, v)` are the unknowns of one Levenberg-Marquardt problem,
  `min_{P, uv} sum_i w_i |S(P; chart_i, u_i, v_i) - x_i|^2 + regularisation`, solved with
  `optimistix.least_squares` in rounds of a few steps; between rounds, points whose `(u, v)` left `[0, 1]^2`
  walk into the neighbouring chart, robust weights and the preconditioner are refreshed, and targets with a
  clearly closer sample of the surface are re-seeded there.
- `"closest_point"` (ICP-like alternation): (a) foot points from a KD-tree over the refined surface refined by
  Newton steps on the limit surface, (b) a Gauss-Newton (or Levenberg-Marquardt) solve for the cage with
  the correspondences fixed, point-to-plane (default) or point-to-point residuals.

All linear algebra is matrix free: the residual Jacobian is only applied (forward mode) and transposed,
inside a CGLS inner solver (or any lineax solver given), so memory grows linearly with the number of points.
The solve runs in variables scaled by a block-Jacobi preconditioner: one scale per cage vertex (from the
diagonal of `J^T J`, data and regularisation) and the exact inverse square root of each point's 2x2 `(u, v)`
block `J_uv^T J_uv`. Coordinates are normalised (centred on the target's bounding box, divided by its
diagonal) so float32 works at any scale; every tolerance and weight is relative to that diagonal.
"""

import time

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .._errors import InputError
from .._mesh import Mesh
from .._operator import StencilOperator, _default_dtype, check_positions, refinement_matrices, compose
from ._charts import ChartAtlas
from ._correspondence import SurfaceSamples, closest_points, project_points
from ._linear import CGLS, as_linear_solver
from ._progress import Progress
from ._regularizers import Regularization, resolve_regularization, thin_plate_matrix
from ._residuals import ROBUST_LOSSES, robust_objective, robust_scale, robust_weights, surface_points
from ._results import RESULTS, Correspondences, FitError, FitHistory, FitResult
from ._scan import check_targets

__all__ = ["fit_cage", "METHODS"]

METHODS = ("lifted", "closest_point")
RESIDUALS = ("plane", "point")
_TANGENT_WEIGHT = 0.05  # point-to-plane keeps 5% of the tangential error, so the cage cannot slide freely
_DEFAULT_MAX_STEPS = {"lifted": 40, "closest_point": 40}


def fit_cage(
    mesh: Mesh,
    init_positions,
    target_points,
    *,
    method: str = "lifted",
    levels: int = 2,
    regularization=Regularization(),
    robust: str | None = None,
    robust_scale: float | None = None,
    residual: str = "plane",
    max_steps: int | None = None,
    tol: float = 1e-4,
    solver=None,
    linear_solver=None,
    lm_steps: int = 5,
    newton_steps: int = 5,
    samples_per_side: int = 2,
    reseed: bool = True,
    progress: bool = True,
    throw: bool = True,
    evaluator=None,
    callback=None,
) -> FitResult:
    """Fits the cage `init_positions` of `mesh` so that its limit surface passes through `target_points`.

    **Arguments:**

    - `mesh`: the cage's `Mesh` (topology fixed; any polygons, closed or open).
    - `init_positions`: `(n_vertices, 3)` starting cage.
    - `target_points`: `(n, 3)` scan points (e.g. from `ccjax.load_scan`).
    - `method`: `"lifted"` (joint Levenberg-Marquardt over the cage and every point's `(u, v)`, the default)
      or `"closest_point"` (alternate foot points and a Gauss-Newton cage solve).
    - `levels`: refinement level `k >= 1` of the surface used for the KD-tree and for the smoothness term.
    - `regularization`: a `Regularization`, a float (smoothness weight, constant), a dict of its fields, or
      `None`. The default (thin-plate-like smoothness decaying from 0.1 to 0.001, no pull) needs no tuning.
    - `robust`: `None` (least squares), `"huber"` or `"cauchy"` (iteratively reweighted).
    - `robust_scale`: the robust loss's scale in data units; default `2.5 x 1.4826 x median distance`
      (re-estimated every iteration, at least 0.05% of the diagonal).
    - `residual`: `closest_point` only: `"plane"` (point-to-plane) or `"point"` (point-to-point).
    - `max_steps`: the most outer iterations (LM rounds for `lifted`, alternations for `closest_point`),
      default 40.
    - `tol`: convergence tolerance relative to the target's bounding-box diagonal: stop once the smoothness
      weight has reached its final value and an iteration moves no cage vertex by more than `tol x diag`
      and improves the RMS distance by less than `0.01 x tol x diag`.
    - `solver`: an optimistix least-squares solver, or `"levenberg_marquardt"` / `"gauss_newton"`. Defaults:
      `LevenbergMarquardt` for `lifted`, `GaussNewton` for `closest_point`, both with `linear_solver`.
    - `linear_solver`: the inner lineax solver (default `ccjax.CGLS()`, matrix free); others such as
      `lineax.LSMR(...)` are wrapped so that their `max_steps` counts as an inexact step.
    - `lm_steps`: `lifted` only: solver steps per round.
    - `newton_steps`: Newton steps refining each foot point on the limit surface.
    - `samples_per_side`: KD-tree samples per level-`k` quad side (`samples_per_side^2` per quad).
    - `reseed`: `lifted` only: move targets whose nearest surface sample is clearly closer than their current
      surface point there between rounds.
    - `progress`: show a progress bar on a terminal (never when stderr is not a terminal).
    - `throw`: raise `FitError` when the fit diverges or hits NaN (otherwise report it in `result.result`).
    - `evaluator`: a limit evaluator to use instead of `ccjax.LimitEvaluator(mesh)`.
    - `callback`: called as `callback(iteration, positions, history)` after every iteration.

    **Returns:** a `FitResult` (`.positions`, `.correspondences`, `.history`, `.result`, `.message`).

    Raises `InputError` for bad shapes, NaN/Inf or empty targets, `ValueError` for bad options.

    !!! Example
        ```python
        mesh, cage = ccjax.bundled_cage("spot")
        points = ccjax.bundled_points("spot")
        result = ccjax.fit_cage(mesh, cage, points)
        ccjax.save_obj("fitted.obj", mesh, result.positions)
        ```
    """
    start = time.perf_counter()
    options = _check_options(mesh, method, levels, robust, robust_scale, residual, max_steps, tol, lm_steps,
                             newton_steps, samples_per_side)
    regularization = resolve_regularization(regularization)
    cage = check_positions(mesh, init_positions)
    if cage.shape[1] != 3:
        raise InputError(f"init_positions must have shape (n_vertices, 3), got {cage.shape}")
    targets = check_targets(target_points)
    problem = _Problem(mesh, cage, targets, levels, evaluator, samples_per_side, options["dtype"])
    max_steps = _DEFAULT_MAX_STEPS[method] if max_steps is None else int(max_steps)
    solver = _resolve_solver(solver, method, as_linear_solver(linear_solver))
    runner = _LiftedRun if method == "lifted" else _ClosestPointRun
    run = runner(problem, regularization, robust, robust_scale, residual, solver, lm_steps, newton_steps, reseed)
    return run.fit(max_steps, tol, progress, throw, callback, start)


# --------------------------------------------------------------------------------------------- set-up


def _check_options(mesh, method, levels, robust, scale, residual, max_steps, tol, lm_steps, newton_steps, per_side):
    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh must be a ccjax.Mesh, got {type(mesh).__name__}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if isinstance(levels, bool) or int(levels) != levels or levels < 1:
        raise ValueError(f"levels must be an integer >= 1 (the refined surface of the KD-tree), got {levels!r}")
    if robust not in ROBUST_LOSSES:
        raise ValueError(f"robust must be one of {ROBUST_LOSSES}, got {robust!r}")
    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"robust_scale must be a positive number, got {scale!r}")
    if residual not in RESIDUALS:
        raise ValueError(f"residual must be one of {RESIDUALS}, got {residual!r}")
    if max_steps is not None and (int(max_steps) != max_steps or max_steps < 0):
        raise ValueError(f"max_steps must be a non-negative integer, got {max_steps!r}")
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol must be a non-negative number, got {tol!r}")
    for name, value in (("lm_steps", lm_steps), ("newton_steps", newton_steps), ("samples_per_side", per_side)):
        if int(value) != value or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if mesh.has_tags or mesh.is_boundary_edge.any():
        pass  # supported as far as the evaluator supports them; it raises NotImplementedError otherwise
    return {"dtype": _default_dtype()}


def _resolve_solver(solver, method, linear_solver):
    if solver is None:
        solver = "levenberg_marquardt" if method == "lifted" else "gauss_newton"
    if isinstance(solver, str):
        name = solver.lower().replace("-", "_")
        if name in ("levenberg_marquardt", "lm"):
            return optx.LevenbergMarquardt(rtol=1e-8, atol=1e-10, norm=optx.rms_norm, linear_solver=linear_solver)
        if name in ("gauss_newton", "gn"):
            return optx.GaussNewton(rtol=1e-8, atol=1e-10, norm=optx.rms_norm, linear_solver=linear_solver)
        raise ValueError(f"solver must be 'levenberg_marquardt', 'gauss_newton' or an optimistix solver, got {solver!r}")
    if isinstance(solver, optx.AbstractLeastSquaresSolver):
        return solver
    raise TypeError(f"solver must be an optimistix least-squares solver or a name, got {solver!r}")


class _Problem:
    """Everything fixed during a fit, in normalised coordinates (`(x - centre) / diagonal`)."""

    def __init__(self, mesh, cage, targets, levels, evaluator, per_side, dtype):
        lo, hi = targets.min(axis=0), targets.max(axis=0)
        self.centre = 0.5 * (lo + hi)
        self.diagonal = float(np.linalg.norm(hi - lo))
        if not self.diagonal > 0:
            raise InputError(
                f"target_points span no volume: all {len(targets)} points coincide at {np.round(lo, 6).tolist()}"
            )
        self.mesh = mesh
        self.levels = int(levels)
        self.dtype = dtype
        self.targets = (targets - self.centre) / self.diagonal
        self.cage0 = (cage - self.centre) / self.diagonal
        self.n_points = len(targets)
        meshes, matrices = refinement_matrices(mesh, self.levels)
        self.atlas = ChartAtlas(mesh, meshes[1])
        self.refined_mesh = meshes[-1]
        self.subdivision = compose(matrices, mesh.n_vertices)
        self.samples = SurfaceSamples(self.atlas, self.levels, per_side)
        self.quad_lookup = _QuadLookup(self.atlas, self.levels, self.refined_mesh)
        if evaluator is None:
            from .. import LimitEvaluator

            evaluator = LimitEvaluator(mesh)
        self.evaluator = evaluator
        self.thin_plate = thin_plate_matrix(self.refined_mesh, self.subdivision, self.levels)
        self.thin_plate_op = StencilOperator.from_scipy(self.thin_plate, dtype=dtype)
        self.thin_plate_diag = np.asarray(self.thin_plate.multiply(self.thin_plate).sum(axis=0)).ravel()
        self.subdivision_sq = sp.csr_array(self.subdivision.multiply(self.subdivision))
        self.device_targets = jnp.asarray(self.targets, dtype)

    def device(self, array):
        return jnp.asarray(array, self.dtype)

    def evaluate(self, points, chart, uv):
        """Numpy `(position, du, dv)` of the surface of `points` at `(chart, uv)`."""
        out = _evaluate(self.evaluator, self.device(points), jnp.asarray(chart, jnp.int32), self.device(uv))
        return tuple(np.asarray(a, dtype=np.float64) for a in out)

    def vertex_scales(self, chart, uv, weights, smooth_weight, pull_weight):
        """`(V,)` Jacobi scales of the cage block: `diag(J^T J)^(-1/2)` (data term approximated on level k)."""
        vertex = self.quad_lookup.nearest_vertex(chart, uv)
        mass = np.bincount(vertex, weights=weights, minlength=self.refined_mesh.n_vertices)
        data = self.subdivision_sq.T @ mass
        diag = data + smooth_weight * self.thin_plate_diag + pull_weight
        floor = 1e-6 * max(float(diag.max()), 1e-30)
        return 1.0 / np.sqrt(np.maximum(diag, floor))


class _QuadLookup:
    """Maps chart points to the level-`k` quad containing them and its nearest vertex."""

    def __init__(self, atlas: ChartAtlas, levels: int, refined_mesh: Mesh):
        frames = atlas.frames(levels)
        self.frames = frames
        self.n = 2**levels
        size = np.abs(frames.ex).sum(axis=1)
        cells = np.rint(1.0 / size).astype(np.int64)  # quads per chart side: 2^k (quad) or 2^(k-1)
        centre = frames.origin + 0.5 * frames.ex + 0.5 * frames.ey
        self.cells_of_chart = np.zeros(atlas.n_charts, dtype=np.int64)
        self.cells_of_chart[frames.chart] = cells
        ij = np.minimum(np.floor(centre * cells[:, None]).astype(np.int64), cells[:, None] - 1)
        self.offsets = np.zeros(atlas.n_charts + 1, dtype=np.int64)
        np.cumsum(self.cells_of_chart**2, out=self.offsets[1:])
        self.table = np.empty(self.offsets[-1], dtype=np.int64)
        self.table[self.offsets[frames.chart] + ij[:, 0] * cells + ij[:, 1]] = np.arange(len(frames.chart))
        self.quad_verts = refined_mesh.face_verts.reshape(-1, 4)

    def quad(self, chart, uv):
        cells = self.cells_of_chart[chart]
        ij = np.clip(np.floor(uv * cells[:, None]).astype(np.int64), 0, cells[:, None] - 1)
        return self.table[self.offsets[chart] + ij[:, 0] * cells + ij[:, 1]]

    def nearest_vertex(self, chart, uv):
        quad = self.quad(chart, uv)
        st = self.frames.to_local(quad, uv)
        corner = np.where(st[:, 1] < 0.5, np.where(st[:, 0] < 0.5, 0, 1), np.where(st[:, 0] < 0.5, 3, 2))
        return self.quad_verts[quad, corner]


@eqx.filter_jit
def _evaluate(evaluator, points, chart, uv):
    return evaluator.evaluate(points, chart, uv[:, 0], uv[:, 1], derivatives=1)


def _uv_scales(du, dv, weights):
    """`(n, 2, 2)` inverse square roots of the `(u, v)` blocks `w [du dv]^T [du dv]` (regularised)."""
    J = np.stack([du, dv], axis=2) * np.sqrt(weights)[:, None, None]
    H = np.einsum("nki,nkj->nij", J, J)
    trace = np.trace(H, axis1=1, axis2=2)
    typical = max(float(np.median(trace)), 1e-30)
    H = H + (1e-6 * typical + 1e-3 * trace)[:, None, None] * np.eye(2)
    values, vectors = np.linalg.eigh(H)
    return np.einsum("nij,nj,nkj->nik", vectors, 1.0 / np.sqrt(values), vectors)


# ------------------------------------------------------------------------------------------ the runs


class _Run:
    """The outer loop shared by both methods: history, robust weights, stopping rules, failures."""

    method = ""

    def __init__(self, problem, regularization, robust, scale, residual, solver, lm_steps, newton_steps, reseed):
        self.p = problem
        self.reg = regularization
        self.robust = robust
        self.scale = None if scale is None else scale / problem.diagonal
        self.residual = residual
        self.solver = solver
        self.lm_steps = int(lm_steps)
        self.newton_steps = int(newton_steps)
        self.reseed = reseed
        self.positions = problem.cage0.copy()
        self.weights = np.ones(problem.n_points)

    # -- pieces the methods use

    def project(self, positions, chart=None, uv=None):
        """Foot points: from the KD-tree when `chart` is None, else Newton from the given start."""
        evaluate = lambda c, w: self.p.evaluate(positions, c, w)  # noqa: E731
        if chart is None:
            return closest_points(evaluate, self.p.targets, self.p.samples, self.p.atlas, newton_steps=self.newton_steps)
        return project_points(evaluate, self.p.targets, chart, uv, self.p.atlas, steps=self.newton_steps)

    def update_weights(self, distances):
        if self.robust is None:
            self.weights = np.ones_like(distances)
            self.current_scale = None
            return
        self.current_scale = self.scale if self.scale is not None else robust_scale(distances, 5e-4)
        self.weights = robust_weights(distances, self.robust, self.current_scale)

    def weights_of(self, iteration):
        n = self.p.n_points
        smooth = self.reg.smoothness_at(iteration) * n / self.p.refined_mesh.n_vertices
        pull = self.reg.pull * n / self.p.mesh.n_vertices
        return smooth, pull

    def objective(self, positions, distances, iteration):
        """Robust data energy + regularisation, per target point (units: diagonal^2)."""
        smooth, pull = self.weights_of(iteration)
        if self.robust is None:
            data = 0.5 * np.sum(distances**2)
        else:
            data = np.sum(robust_objective(distances, self.robust, self.current_scale))
        thin = self.p.thin_plate @ positions
        regular = 0.5 * smooth * np.sum(thin**2) + 0.5 * pull * np.sum((positions - self.p.cage0) ** 2)
        return float((data + regular) / self.p.n_points)

    # -- the loop

    def fit(self, max_steps, tol, progress, throw, callback, start):
        history = FitHistory()
        bar = Progress(max_steps, f"fit {self.method}", enabled=progress)
        t0 = time.perf_counter()
        distances = self.initialise()
        self.update_weights(distances)
        loss = self.objective(self.positions, distances, 0)
        self._record(history, loss, distances, time.perf_counter() - t0, start, 0)
        result, best = RESULTS.max_iterations, (self.positions.copy(), self.state(), distances, loss)
        iteration = 0
        try:
            for iteration in range(1, max_steps + 1):
                t0 = time.perf_counter()
                previous = self.positions.copy()
                previous_rms = np.sqrt(np.mean(distances**2))
                distances, steps = self.iterate(iteration - 1)
                loss = self.objective(self.positions, distances, iteration - 1)
                self._record(history, loss, distances, time.perf_counter() - t0, start, steps)
                if not (np.isfinite(loss) and np.all(np.isfinite(self.positions))):
                    result = RESULTS.fit_nonfinite
                    break
                if loss > 1e6 * max(history.loss[0], 1e-30) or history.rms[-1] > 10 * self.p.diagonal:
                    result = RESULTS.fit_diverged
                    break
                best = (self.positions.copy(), self.state(), distances, loss)
                self.update_weights(distances)
                bar.update(iteration, loss=loss, rms=history.rms[-1] / self.p.diagonal)
                if callback is not None:
                    callback(iteration, self.p.centre + self.p.diagonal * self.positions, history)
                final_weights = self.reg.smoothness_at(iteration - 1) <= self.reg.smoothness
                moved = np.abs(self.positions - previous).max()
                gained = previous_rms - np.sqrt(np.mean(distances**2))
                if final_weights and moved <= tol and gained <= 0.01 * tol:
                    result = RESULTS.converged
                    break
                if steps == 0:
                    result = RESULTS.stalled
                    break
        finally:
            bar.close()
        positions, state, distances, loss = best
        self.positions = positions
        self.restore(state)
        chart, uv, distances = self.finish()
        history.finish()
        fit = FitResult(
            positions=self.p.centre + self.p.diagonal * positions,
            correspondences=Correspondences(chart, uv[:, 0].copy(), uv[:, 1].copy()),
            history=history,
            result=result,
            message=RESULTS[result] if result != RESULTS.successful else "",
            method=self.method,
            n_iterations=iteration,
            diagonal=self.p.diagonal,
            weights=self.weights.copy(),
            distances=self.p.diagonal * distances,
        )
        if throw and result in (RESULTS.fit_nonfinite, RESULTS.fit_diverged):
            raise FitError(f"fit_cage({self.method}) failed at iteration {iteration}: {fit.message}", fit)
        return fit

    def _record(self, history, loss, distances, step_time, start, steps):
        d = self.p.diagonal * distances
        history.append(
            loss=loss,
            rms=np.sqrt(np.mean(d**2)) if d.size else 0.0,
            max=d.max() if d.size else 0.0,
            step_time=step_time,
            time=time.perf_counter() - start,
            solver_steps=steps,
        )

    def finish(self):
        """Final foot points (a few Newton steps from the current correspondences)."""
        chart, uv, position, _, _ = self.project(self.positions, self.chart, self.uv)
        return chart, uv, np.linalg.norm(position - self.p.targets, axis=1)

    def state(self):
        return (self.chart.copy(), self.uv.copy(), self.weights.copy())

    def restore(self, state):
        self.chart, self.uv, self.weights = state


class _ClosestPointRun(_Run):
    method = "closest_point"

    def initialise(self):
        self.chart, self.uv, position, self.du, self.dv = self.project(self.positions)
        return np.linalg.norm(position - self.p.targets, axis=1)

    def iterate(self, iteration):
        p = self.p
        smooth, pull = self.weights_of(iteration)
        normal = np.cross(self.du, self.dv)
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-30)
        scales = p.vertex_scales(self.chart, self.uv, self.weights, smooth, pull)
        tangent = _TANGENT_WEIGHT if self.residual == "plane" else 1.0
        args = (
            p.evaluator,
            p.thin_plate_op,
            p.device(self.positions),
            jnp.asarray(self.chart, jnp.int32),
            p.device(self.uv),
            p.device(normal),
            p.device_targets,
            p.device(np.sqrt(self.weights)),
            p.device(np.sqrt(smooth)),
            p.device(np.sqrt(pull)),
            p.device(p.cage0),
            p.device(scales),
            p.device(np.sqrt(tangent)),
        )
        positions, steps, _ = _closest_point_solve(self.solver, self.lm_steps, *args)
        self.positions = np.asarray(positions, dtype=np.float64)
        self.chart, self.uv, position, self.du, self.dv = self.project(self.positions)
        return np.linalg.norm(position - p.targets, axis=1), int(steps)


class _LiftedRun(_Run):
    method = "lifted"

    def initialise(self):
        self.chart, self.uv, position, self.du, self.dv = self.project(self.positions)
        return np.linalg.norm(position - self.p.targets, axis=1)

    def iterate(self, iteration):
        p = self.p
        smooth, pull = self.weights_of(iteration)
        scales = p.vertex_scales(self.chart, self.uv, self.weights, smooth, pull)
        uv_scales = _uv_scales(self.du, self.dv, self.weights)
        args = (
            p.evaluator,
            p.thin_plate_op,
            p.device(self.positions),
            jnp.asarray(self.chart, jnp.int32),
            p.device(self.uv),
            p.device_targets,
            p.device(np.sqrt(self.weights)),
            p.device(np.sqrt(smooth)),
            p.device(np.sqrt(pull)),
            p.device(p.cage0),
            p.device(scales),
            p.device(uv_scales),
        )
        positions, uv, steps, _ = _lifted_solve(self.solver, self.lm_steps, *args)
        self.positions = np.asarray(positions, dtype=np.float64)
        self.chart, self.uv = p.atlas.walk(self.chart, np.asarray(uv, dtype=np.float64))
        position, self.du, self.dv = p.evaluate(self.positions, self.chart, self.uv)
        distances = np.linalg.norm(position - p.targets, axis=1)
        if self.reseed:
            distances = self._reseed(distances, position)
        return distances, int(steps)

    def _reseed(self, distances, position):
        """Moves targets to the nearest surface sample where that is clearly closer than their surface point."""
        p = self.p
        site = p.evaluate(self.positions, p.samples.chart, p.samples.uv)[0]
        sample_distance, nearest = cKDTree(site).query(p.targets, workers=-1)
        move = np.flatnonzero(sample_distance < 0.5 * distances)
        if move.size:
            chart, uv, moved_position, du, dv = project_points(
                lambda c, w: p.evaluate(self.positions, c, w),
                p.targets[move],
                p.samples.chart[nearest[move]],
                p.samples.uv[nearest[move]],
                p.atlas,
                steps=self.newton_steps,
            )
            moved_distance = np.linalg.norm(moved_position - p.targets[move], axis=1)
            better = moved_distance < distances[move]
            idx = move[better]
            self.chart[idx], self.uv[idx] = chart[better], uv[better]
            self.du[idx], self.dv[idx] = du[better], dv[better]
            distances[idx] = moved_distance[better]
        return distances


# ----------------------------------------------------------------------------------- jitted solves


@eqx.filter_jit
def _lifted_solve(solver, max_steps, evaluator, thin_plate, P0, chart, uv0, targets, sqrt_w, sqrt_smooth,
                  sqrt_pull, cage0, scales, uv_scales):
    def unscale(z):
        zP, zuv = z
        P = P0 + scales[:, None] * zP
        uv = uv0 + jnp.einsum("nij,nj->ni", uv_scales, zuv)
        return P, uv

    def residuals(z, _):
        P, uv = unscale(z)
        data = sqrt_w[:, None] * (surface_points(evaluator, P, chart, uv) - targets)
        return data, sqrt_smooth * thin_plate(P), sqrt_pull * (P - cage0)

    z0 = (jnp.zeros_like(P0), jnp.zeros_like(uv0))
    sol = optx.least_squares(residuals, solver, z0, max_steps=max_steps, throw=False)
    P, uv = unscale(sol.value)
    return P, uv, _accepted_steps(sol), sol.result


@eqx.filter_jit
def _closest_point_solve(solver, max_steps, evaluator, thin_plate, P0, chart, uv, normal, targets, sqrt_w,
                         sqrt_smooth, sqrt_pull, cage0, scales, sqrt_tangent):
    def residuals(zP, _):
        P = P0 + scales[:, None] * zP
        d = evaluator(P, chart, uv[:, 0], uv[:, 1]) - targets
        along = jnp.sum(d * normal, axis=1, keepdims=True) * normal
        data = sqrt_w[:, None] * (along + sqrt_tangent * (d - along))
        return data, sqrt_smooth * thin_plate(P), sqrt_pull * (P - cage0)

    sol = optx.least_squares(residuals, solver, jnp.zeros_like(P0), max_steps=max_steps, throw=False)
    return P0 + scales[:, None] * sol.value, _accepted_steps(sol), sol.result


def _accepted_steps(sol):
    state = sol.state
    return getattr(state, "num_accepted_steps", sol.stats["num_steps"])



