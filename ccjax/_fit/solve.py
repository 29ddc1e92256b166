"""`fit_cage`: fit a control cage's Catmull-Clark limit surface to target points.

Two methods share the set-up (normalisation, correspondences, regularisation, robust weights, stopping rules):

- `"lifted"` (Cashman & Fitzgibbon, TPAMI 2013; Taylor et al., CVPR 2014): the cage `P` and every target's
  surface coordinates `(u, v)` are the unknowns of one Levenberg-Marquardt problem,
  `min_{P, uv} sum_i w_i |S(P; chart_i, u_i, v_i) - x_i|^2 + regularisation`, solved with
  `optimistix.least_squares` in rounds of a few steps; between rounds, points whose `(u, v)` left `[0, 1]^2`
  walk into the neighbouring chart, take two Newton steps in `(u, v)` with the cage fixed, robust weights
  and the preconditioner are refreshed, and targets with a clearly closer sample of the surface are re-seeded
  there. The Levenberg-Marquardt damping is carried from round to round (`CarriedTrustRegion`). Each damped
  step is solved by `SchurCG`: the 2x2 `(u, v)` block of every point eliminated exactly, conjugate gradients
  on the cage's Schur complement.
- `"closest_point"` (ICP-like alternation): (a) foot points from a KD-tree over the refined surface refined by
  Newton steps on the limit surface, (b) a Gauss-Newton (or Levenberg-Marquardt) solve for the cage with
  the correspondences fixed, point-to-plane (default) or point-to-point residuals.

All linear algebra is matrix free: the residual Jacobian is only applied (forward mode) and transposed,
inside `SchurCG` / `CGLS` (or any lineax solver given), so memory grows linearly with the number of points.
The solve runs in variables scaled by a block-Jacobi preconditioner: one scale per cage vertex (from the
diagonal of `J^T J`, data and regularisation) and the exact inverse square root of each point's 2x2 `(u, v)`
block `J_uv^T J_uv` (so Levenberg-Marquardt's damping is Marquardt's scaled one). Coordinates are normalised (centred on the target's bounding box, divided by its
diagonal) so float32 works at any scale; every tolerance and weight is relative to that diagonal.
"""

import hashlib
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .._errors import InputError
from .._inputs import check_points, check_positions
from .._limit.evaluator import LimitEvaluator
from .._operators.stencil import StencilOperator, default_dtype
from .._ptex import PtexCharts
from .._refinement.hierarchy import compose, hierarchy
from .._topology.mesh import Mesh
from .correspondence import SurfaceSamples, closest_points, project_points
from .linear import CGLS, SchurCG, as_linear_solver
from .progress import Progress
from .regularizers import Regularization, resolve_regularization, thin_plate_factors
from .residuals import ROBUST_LOSSES, robust_objective, robust_scale, robust_weights, surface_points
from .results import RESULTS, Correspondences, FitError, FitHistory, FitResult

__all__ = ["METHODS", "fit_cage"]

_REPROJECT_STEPS = 2  # lifted: Newton steps in (u, v) between LM rounds
_RESEED_RATIO = 0.5  # lifted: re-seed targets whose nearest surface sample is this much closer
METHODS = ("lifted", "closest_point")
RESIDUALS = ("plane", "point")
_SCALE_FLOOR = 0.1  # least diagonal of a cage vertex, relative to the typical data diagonal
_MAX_CHUNK = 65536  # points per evaluation call outside the solves
_TANGENT_WEIGHT = 0.05  # point-to-plane keeps 5% of the tangential error, so the cage cannot slide freely
_DEFAULT_MAX_STEPS = {"lifted": 40, "closest_point": 40}


def fit_cage(
    mesh: Mesh,
    init_positions,
    target_points,
    *,
    method: str = "lifted",
    levels: int = 2,
    regularization=None,
    robust: str | None = None,
    robust_scale: float | None = None,
    residual: str = "plane",
    coverage: float = 0.0,
    max_steps: int | None = None,
    tol: float = 1e-4,
    solver=None,
    linear_solver=None,
    lm_steps: int | None = None,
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
      `0` for none. The default (`None`: `Regularization()`, thin-plate-like smoothness decaying from 0.1
      to 0.001, no pull) needs no tuning.
    - `robust`: `None` (least squares), `"huber"` or `"cauchy"` (iteratively reweighted).
    - `robust_scale`: the robust loss's scale in data units; default `2.5 x 1.4826 x median distance`
      (re-estimated every iteration, at least 0.05% of the diagonal).
    - `residual`: `closest_point` only: `"plane"` (point-to-plane) or `"point"` (point-to-point).
    - `coverage`: weight of an optional surface -> scan term (one site per level-`k` quad pulled toward its
      nearest target point, point-to-plane, Cauchy-reweighted so that sites over holes drop out); `0` (the
      default) fits scan -> surface only, as the lifted formulation does. It helps poor starts where the
      surface spans gaps between parts of the scan; on clean scans it adds a small bias from point spacing.
    - `max_steps`: the most outer iterations (LM rounds for `lifted`, alternations for `closest_point`),
      default 40.
    - `tol`: convergence tolerance relative to the target's bounding-box diagonal: stop once the smoothness
      weight has reached its final value and two iterations in a row improve the RMS distance by less than
      `0.1 x tol x diag` or move no cage vertex by more than `tol x diag`.
    - `solver`: an optimistix least-squares solver, or `"levenberg_marquardt"` / `"gauss_newton"`. Defaults:
      `LevenbergMarquardt` for `lifted`, `GaussNewton` for `closest_point`, both with `linear_solver`.
    - `linear_solver`: the inner lineax solver (default `ccjax.CGLS()`, matrix free); others such as
      `lineax.LSMR(...)` are wrapped so that their `max_steps` counts as an inexact step.
    - `lm_steps`: optimistix solver steps per outer iteration (default 5 for `lifted`, 2 for
      `closest_point`, whose cage problem is linear).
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
        points, _ = ccjax.bundled_scan("spot")
        result = ccjax.fit_cage(mesh, cage, points)
        ccjax.save_obj("fitted.obj", mesh, result.positions)
        ```
    """
    start = time.perf_counter()
    if lm_steps is None:
        lm_steps = 5 if method == "lifted" else 2
    options = _check_options(mesh, method, levels, robust, robust_scale, residual, max_steps, tol, lm_steps,
                             newton_steps, samples_per_side)
    if not (np.isfinite(coverage) and coverage >= 0):
        raise ValueError(f"coverage must be a non-negative number, got {coverage!r}")
    regularization = Regularization() if regularization is None else resolve_regularization(regularization)
    cage = check_positions(mesh, init_positions)
    if cage.shape[1] != 3:
        raise InputError(f"init_positions must have shape (n_vertices, 3), got {cage.shape}")
    targets = check_points(target_points)
    problem = _Problem(mesh, cage, targets, levels, evaluator, samples_per_side, options["dtype"])
    max_steps = _DEFAULT_MAX_STEPS[method] if max_steps is None else int(max_steps)
    default_linear = SchurCG(rtol=1e-2, max_steps=12) if method == "lifted" else CGLS()
    solver = _resolve_solver(solver, method, as_linear_solver(linear_solver, default_linear))
    runner = _LiftedRun if method == "lifted" else _ClosestPointRun
    run = runner(problem, regularization, robust, robust_scale, residual, solver, lm_steps, newton_steps, reseed)
    run.coverage = float(coverage)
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
    return {"dtype": default_dtype()}


class CarriedTrustRegion(optx.ClassicalTrustRegion):
    """optimistix's classical trust region with Levenberg-Marquardt's usual cutoffs and a given start.

    optimistix's default only widens the region when the model predicts the reduction to within 1%, so the
    damping of Levenberg-Marquardt stays near its start and the end game converges linearly. Here a step
    that achieves 3/4 of its predicted reduction widens it (x2), and `initial_step_size` lets a fit that
    runs in rounds carry the damping from one round to the next (it is a pytree leaf: no recompilation).
    """

    high_cutoff: float = 0.75
    low_cutoff: float = 0.01
    high_constant: float = 2.0
    low_constant: float = 0.25
    initial_step_size: jax.Array | float = 1.0

    def init(self, y, f_info_struct):
        state = super().init(y, f_info_struct)
        return eqx.tree_at(lambda s: s.step_size, state, jnp.asarray(self.initial_step_size, state.step_size.dtype))


def _with_step_size(solver, step_size):
    """`solver` starting its trust region at `step_size` when it uses a `CarriedTrustRegion`."""
    if isinstance(getattr(solver, "search", None), CarriedTrustRegion):
        return eqx.tree_at(lambda s: s.search.initial_step_size, solver, jnp.asarray(step_size))
    return solver


def _final_step_size(sol):
    search = getattr(sol.state, "search_state", None)
    return getattr(search, "step_size", None)


def _resolve_solver(solver, method, linear_solver):
    if solver is None:
        solver = "levenberg_marquardt" if method == "lifted" else "gauss_newton"
    if isinstance(solver, str):
        name = solver.lower().replace("-", "_")
        if name in ("levenberg_marquardt", "lm"):
            lm = optx.LevenbergMarquardt(rtol=1e-8, atol=1e-10, norm=optx.rms_norm, linear_solver=linear_solver)
            return eqx.tree_at(lambda s: s.search, lm, CarriedTrustRegion(initial_step_size=jnp.asarray(1.0)))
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
        meshes, matrices = hierarchy(mesh, self.levels)
        self.atlas = PtexCharts(mesh, refined=meshes[1:])
        self.refined_mesh = meshes[-1]
        self.subdivision = compose(matrices, mesh.n_vertices)
        self.samples = SurfaceSamples(self.atlas, self.levels, per_side)
        self.coverage_sites = SurfaceSamples(self.atlas, self.levels, 1)
        self.target_tree = cKDTree(self.targets)
        self.evaluator = shared_evaluator(mesh, dtype) if evaluator is None else evaluator
        factors = thin_plate_factors(self.refined_mesh, matrices)
        self.thin_plate = compose(factors, mesh.n_vertices)
        self.thin_plate_op = StencilOperator.from_factors(factors, [f.T for f in factors[::-1]], dtype=dtype)
        self.thin_plate_diag = np.asarray(self.thin_plate.multiply(self.thin_plate).sum(axis=0)).ravel()
        self.subdivision_sq = sp.csr_array(self.subdivision.multiply(self.subdivision))
        self.device_targets = jnp.asarray(self.targets, dtype)
        self.chunk = min(_bucket(max(self.n_points, len(self.samples))), _MAX_CHUNK)

    def device(self, array):
        return jnp.asarray(array, self.dtype)

    def evaluate(self, points, chart, uv):
        """Numpy `(position, du, dv)` of the surface of `points` at `(chart, uv)`.

        Evaluated in chunks of one fixed size per fit (padded), so every call reuses one compiled function.
        """
        n = len(chart)
        chunk = self.chunk
        device_points = self.device(points)
        parts = []
        for begin in range(0, max(n, 1), chunk):
            c = np.zeros(chunk, np.int32)
            w = np.full((chunk, 2), 0.5)
            size = min(chunk, n - begin)
            c[:size] = chart[begin : begin + size]
            w[:size] = np.clip(uv[begin : begin + size], 0.0, 1.0)
            out = _evaluate(self.evaluator, device_points, jnp.asarray(c), self.device(w))
            parts.append([np.asarray(a, dtype=np.float64)[:size] for a in out])
        result = tuple(np.concatenate([part[k] for part in parts]) for k in range(3))
        if not all(np.isfinite(a).all() for a in result):
            raise _NonFinite("the limit surface evaluated to NaN or Inf")
        return result

    def vertex_scales(self, chart, uv, weights, smooth_weight, pull_weight, extra=None):
        """`(V,)` Jacobi scales of the cage block: `diag(J^T J)^(-1/2)` (data term approximated on level k).

        `extra`: more point rows `(chart, uv, weights)` (the coverage sites)."""
        if extra is not None:
            chart = np.concatenate([chart, extra[0]])
            uv = np.concatenate([uv, extra[1]])
            weights = np.concatenate([weights, extra[2]])
        vertex = self.atlas.nearest_vertex(chart, uv, self.levels)
        mass = np.bincount(vertex, weights=weights, minlength=self.refined_mesh.n_vertices)
        data = self.subdivision_sq.T @ mass
        diag = data + smooth_weight * self.thin_plate_diag + pull_weight
        # Vertices with little data get at least a tenth of the typical data curvature: Marquardt's scaled
        # damping would otherwise leave them undamped, and the data-free parts of the surface could fly off.
        with_data = data[data > 0]
        typical = float(np.median(with_data)) if with_data.size else max(float(diag.max()), 1e-30)
        floor = _SCALE_FLOOR * typical
        return 1.0 / np.sqrt(np.maximum(diag, floor))


class _NonFinite(ArithmeticError):
    """NaN or Inf in the cage or on its surface during a fit (turned into `RESULTS.fit_nonfinite`)."""


_EVALUATORS: dict = {}
_MAX_EVALUATORS = 8


def topology_key(mesh: Mesh) -> tuple:
    """A hashable fingerprint of a mesh's topology and tags (equal meshes built twice share it)."""
    parts = (mesh.face_verts, mesh.face_sizes, mesh.edge_sharpness, mesh.vertex_sharpness, mesh.holes)
    digest = hashlib.sha1(b"".join(np.ascontiguousarray(a).tobytes() for a in parts)).hexdigest()
    return (digest, mesh.n_vertices, mesh.boundary, mesh.crease_method, mesh.triangle_rule)


def shared_evaluator(mesh: Mesh, dtype=None):
    """`ccjax.LimitEvaluator(mesh)`, shared by meshes of equal topology within the process.

    The evaluator is a static part of the compiled solves (through its mesh), so sharing it lets every fit of
    a cage topology reuse the compiled code, whichever `Mesh` object the caller built.
    """
    dtype = np.dtype(dtype or default_dtype())
    key = (*topology_key(mesh), dtype.name)
    if key not in _EVALUATORS:
        if len(_EVALUATORS) >= _MAX_EVALUATORS:
            _EVALUATORS.pop(next(iter(_EVALUATORS)))
        _EVALUATORS[key] = LimitEvaluator(mesh, dtype=dtype)
    return _EVALUATORS[key]


def _bucket(n: int) -> int:
    """The smallest of `2^k`, `1.5 x 2^k` (at least 1024) that holds `n`."""
    size = 1024
    while size < n:
        size = size * 3 // 2 if size & (size - 1) == 0 else size * 4 // 3
    return size


@eqx.filter_jit
def _evaluate(evaluator, points, chart, uv):
    return evaluator.evaluate(points, chart, uv[:, 0], uv[:, 1], derivatives=1)


def _finite(array) -> np.ndarray:
    array = np.asarray(array, dtype=np.float64)
    if not np.isfinite(array).all():
        raise _NonFinite("the solver produced NaN or Inf")
    return array


def _uv_scales(du, dv, weights):
    """`(n, 2, 2)` inverse square roots of the `(u, v)` blocks `w [du dv]^T [du dv]` (regularised).

    Closed form for 2x2 SPD `H`: `sqrt(H) = (H + s I) / t`, `s = sqrt(det H)`, `t = sqrt(trace H + 2 s)`.
    """
    a = weights * np.sum(du * du, axis=1)
    b = weights * np.sum(du * dv, axis=1)
    c = weights * np.sum(dv * dv, axis=1)
    trace = a + c
    shift = 1e-6 * max(float(np.median(trace)), 1e-30) + 1e-3 * trace
    a, c = a + shift, c + shift
    s = np.sqrt(np.maximum(a * c - b * b, 0.0))
    t = np.sqrt(a + c + 2.0 * s)
    ra, rb, rc = (a + s) / t, b / t, (c + s) / t  # sqrt(H)
    det = ra * rc - rb * rb
    return np.stack([np.stack([rc, -rb], axis=1), np.stack([-rb, ra], axis=1)], axis=1) / det[:, None, None]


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
        self.step_size = 1.0
        self.coverage = 0.0
        self.coverage_energy = 0.0

    # -- pieces the methods use

    def project(self, positions, chart=None, uv=None, steps=None):
        """Foot points: from the KD-tree when `chart` is None, else Newton from the given start."""
        evaluate = lambda c, w: self.p.evaluate(positions, c, w)
        if chart is None:
            return closest_points(evaluate, self.p.targets, self.p.samples, self.p.atlas, newton_steps=self.newton_steps)
        steps = self.newton_steps if steps is None else steps
        return project_points(evaluate, self.p.targets, chart, uv, self.p.atlas, steps=steps)

    def update_weights(self, distances):
        if self.robust is None:
            self.weights = np.ones_like(distances)
            self.current_scale = None
            return
        self.current_scale = self.scale if self.scale is not None else robust_scale(distances, 5e-4)
        self.weights = robust_weights(distances, self.robust, self.current_scale)

    def coverage_terms(self, positions=None):
        """Surface -> scan residual data: one site per level-k quad, its nearest target point, its normal and
        its weight (`coverage x n / n_sites`, Cauchy-reweighted so sites over holes in the scan drop out)."""
        p = self.p
        sites = p.coverage_sites
        position, du, dv = p.evaluate(self.positions if positions is None else positions, sites.chart, sites.uv)
        distance, nearest = p.target_tree.query(position, workers=-1)
        normal = np.cross(du, dv)
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-30)
        scale = robust_scale(distance, 2e-3)
        weight = self.coverage * p.n_points / len(sites) * robust_weights(distance, "cauchy", scale)
        self.coverage_energy = 0.5 * float(np.sum(weight * distance**2))
        self.coverage_mass = (sites.chart, sites.uv, weight)
        return (jnp.asarray(sites.chart, jnp.int32), p.device(sites.uv), p.device(p.targets[nearest]),
                p.device(normal), p.device(np.sqrt(weight)))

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
        if self.coverage > 0:
            self.coverage_terms(positions)
        thin = self.p.thin_plate @ positions
        regular = 0.5 * smooth * np.sum(thin**2) + 0.5 * pull * np.sum((positions - self.p.cage0) ** 2)
        return float((data + regular + self.coverage_energy) / self.p.n_points)

    # -- the loop

    def fit(self, max_steps, tol, progress, throw, callback, start):
        history = FitHistory()
        bar = Progress(max_steps, f"fit {self.method}", enabled=progress)
        t0 = time.perf_counter()
        try:
            distances = self.initialise()
        except _NonFinite as error:
            raise FitError(f"fit_cage({self.method}): {error} for the initial cage") from None
        self.update_weights(distances)
        loss = self.objective(self.positions, distances, 0)
        self._record(history, loss, distances, time.perf_counter() - t0, start, 0)
        result, best = RESULTS.max_iterations, (self.positions.copy(), self.state(), distances, loss)
        iteration = 0
        quiet_iterations = 0
        try:
            for iteration in range(1, max_steps + 1):
                t0 = time.perf_counter()
                previous = self.positions.copy()
                previous_rms = np.sqrt(np.mean(distances**2))
                try:
                    distances, steps = self.iterate(iteration - 1)
                except _NonFinite:
                    result = RESULTS.fit_nonfinite
                    break
                loss = self.objective(self.positions, distances, iteration - 1)
                moved = float(np.abs(self.positions - previous).max())
                self._record(history, loss, distances, time.perf_counter() - t0, start, steps, moved)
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
                gained = previous_rms - np.sqrt(np.mean(distances**2))
                quiet = final_weights and (gained <= 0.1 * tol or moved <= tol)
                quiet_iterations = quiet_iterations + 1 if quiet else 0
                if quiet_iterations >= 2:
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

    def _record(self, history, loss, distances, step_time, start, steps, moved=0.0):
        d = self.p.diagonal * distances
        history.append(
            loss=loss,
            rms=np.sqrt(np.mean(d**2)) if d.size else 0.0,
            max=d.max() if d.size else 0.0,
            step_time=step_time,
            time=time.perf_counter() - start,
            solver_steps=steps,
            moved=self.p.diagonal * moved,
        )

    def initialise(self):
        """Foot points of every target on the starting surface; returns their distances `(n,)`."""
        return self.reproject()

    def reproject(self):
        """Projects every target afresh onto the current surface; returns the distances `(n,)`."""
        self.chart, self.uv, position, self.du, self.dv = self.project(self.positions)
        return np.linalg.norm(position - self.p.targets, axis=1)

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

    def iterate(self, iteration):
        p = self.p
        smooth, pull = self.weights_of(iteration)
        normal = np.cross(self.du, self.dv)
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-30)
        coverage = self.coverage_terms() if self.coverage > 0 else None
        extra = self.coverage_mass if coverage is not None else None
        scales = p.vertex_scales(self.chart, self.uv, self.weights, smooth, pull, extra)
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
            coverage,
        )
        solver = _with_step_size(self.solver, self.step_size)
        positions, steps, step_size = _closest_point_solve(solver, self.lm_steps, *args)
        if step_size is not None:
            self.step_size = float(np.clip(float(step_size), 1e-4, 1e4))
        self.positions = _finite(positions)
        return self.reproject(), int(steps)


class _LiftedRun(_Run):
    method = "lifted"

    def iterate(self, iteration):
        p = self.p
        smooth, pull = self.weights_of(iteration)
        coverage = self.coverage_terms() if self.coverage > 0 else None
        extra = self.coverage_mass if coverage is not None else None
        scales = p.vertex_scales(self.chart, self.uv, self.weights, smooth, pull, extra)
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
            coverage,
        )
        solver = _with_step_size(self.solver, self.step_size)
        positions, uv, steps, step_size = _lifted_solve(solver, self.lm_steps, *args)
        if step_size is not None:
            self.step_size = float(np.clip(float(step_size), 1e-4, 1e4))
        self.positions = _finite(positions)
        uv = _finite(uv)
        self.chart, self.uv = p.atlas.walk(self.chart, uv)
        # Variable-projection touch: a few Newton steps in (u, v) with the cage fixed (monotone, cheap).
        self.chart, self.uv, position, self.du, self.dv = self.project(
            self.positions, self.chart, self.uv, steps=_REPROJECT_STEPS
        )
        distances = np.linalg.norm(position - p.targets, axis=1)
        if self.reseed:
            distances = self._reseed(distances, position)
        return distances, int(steps)

    def _reseed(self, distances, position):
        """Moves targets to the nearest surface sample where that is clearly closer than their surface point."""
        p = self.p
        site = p.evaluate(self.positions, p.samples.chart, p.samples.uv)[0]
        sample_distance, nearest = cKDTree(site).query(p.targets, workers=-1)
        move = np.flatnonzero(sample_distance < _RESEED_RATIO * distances)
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
                  sqrt_pull, cage0, scales, uv_scales, coverage):
    def unscale(z):
        zP, zuv = z
        P = P0 + scales[:, None] * zP
        uv = uv0 + jnp.einsum("nij,nj->ni", uv_scales, zuv)
        return P, uv

    def residuals(z, _):
        P, uv = unscale(z)
        data = sqrt_w[:, None] * (surface_points(evaluator, P, chart, uv) - targets)
        return data, sqrt_smooth * thin_plate(P), sqrt_pull * (P - cage0), _coverage_residual(evaluator, P, coverage)

    z0 = (jnp.zeros_like(P0), jnp.zeros_like(uv0))
    sol = optx.least_squares(residuals, solver, z0, max_steps=max_steps, throw=False)
    P, uv = unscale(sol.value)
    return P, uv, _accepted_steps(sol), _final_step_size(sol)


@eqx.filter_jit
def _closest_point_solve(solver, max_steps, evaluator, thin_plate, P0, chart, uv, normal, targets, sqrt_w,
                         sqrt_smooth, sqrt_pull, cage0, scales, sqrt_tangent, coverage):
    def residuals(zP, _):
        P = P0 + scales[:, None] * zP
        d = evaluator(P, chart, uv[:, 0], uv[:, 1]) - targets
        data = sqrt_w[:, None] * _plane(d, normal, sqrt_tangent)
        return data, sqrt_smooth * thin_plate(P), sqrt_pull * (P - cage0), _coverage_residual(evaluator, P, coverage)

    sol = optx.least_squares(residuals, solver, jnp.zeros_like(P0), max_steps=max_steps, throw=False)
    return P0 + scales[:, None] * sol.value, _accepted_steps(sol), _final_step_size(sol)


def _plane(d, normal, sqrt_tangent):
    """Point-to-plane residual with a share `sqrt_tangent^2` of the tangential error kept."""
    along = jnp.sum(d * normal, axis=1, keepdims=True) * normal
    return along + sqrt_tangent * (d - along)


def _coverage_residual(evaluator, P, coverage):
    """Surface -> scan residuals (point-to-plane with 5% tangential) at fixed sites; `None` when unused."""
    if coverage is None:
        return None
    chart, uv, nearest, normal, sqrt_w = coverage
    d = evaluator(P, chart, uv[:, 0], uv[:, 1]) - nearest
    return sqrt_w[:, None] * _plane(d, normal, jnp.sqrt(jnp.asarray(_TANGENT_WEIGHT, d.dtype)))


def _accepted_steps(sol):
    state = sol.state
    return getattr(state, "num_accepted_steps", sol.stats["num_steps"])



