"""`fit_cage`: fit a control cage's Catmull-Clark limit surface to target points.

The driver builds the `FitProblem` (normalised data, refinement, charts, operators), then runs the outer loop
that every method shares: the regularisation schedule, the preconditioner and the coverage term of each
iteration (a `Round`), the method's `step`, robust reweighting, the history, the stopping rules, failures and
the best cage so far. The methods (`Lifted`, `ClosestPoint`) hold their own options and jitted solves.

All linear algebra is matrix free: the residual Jacobian is only applied (forward mode) and transposed, inside
`SchurCG` / `CGLS` (or any lineax solver given), so memory grows linearly with the number of points.
"""

import dataclasses
import time
from collections.abc import Callable

import jax
import numpy as np
from jaxtyping import Float

from .._errors import InputError
from .._inputs import check_integer, check_number
from .._limit.evaluator import LimitEvaluator
from .._topology.mesh import Mesh
from .closest_point import ClosestPoint
from .lifted import Lifted
from .method import AbstractFitMethod, FitState
from .problem import CoverageTerms, FitProblem, NonFiniteError
from .progress import Progress
from .regularizers import Regularization, resolve_regularization
from .residuals import Round
from .results import RESULTS, Correspondences, FitError, FitHistory, FitResult, FitStage
from .timing import CompileTimer

__all__ = ["METHODS", "fit_cage"]

METHODS = {"lifted": Lifted, "closest_point": ClosestPoint}


def fit_cage(
    mesh: Mesh,
    cage: Float[np.ndarray, "n_vertices 3"],
    points: Float[np.ndarray, "n 3"],
    method: AbstractFitMethod | str = Lifted(),
    *,
    levels: int = 2,
    regularization: Regularization | float | dict | None = None,
    max_steps: int = 40,
    tol: float = 1e-4,
    progress: bool = True,
    throw: bool = True,
    callback: Callable[[int, np.ndarray, FitHistory], None] | None = None,
    evaluator: LimitEvaluator | None = None,
    surface=None,
) -> FitResult:
    """Fits the cage `cage` of `mesh` so that its limit surface passes through `points`.

    **Arguments:**

    - `mesh`: the cage's `Mesh` (topology fixed; any polygons, closed or open).
    - `cage`: `(n_vertices, 3)` starting cage.
    - `points`: `(n, 3)` target points (e.g. from `ccjax.load_scan`).
    - `method`: `ccjax.Lifted(...)` (joint Levenberg-Marquardt over the cage and every point's `(u, v)`, the
      default) or `ccjax.ClosestPoint(...)` (alternate foot points and a Gauss-Newton cage solve), with their
      options (robust loss, coverage, solver steps, linear solver, ...); `"lifted"` and `"closest_point"`
      stand for the default-constructed methods.
    - `levels`: refinement level `k >= 1` of the surface used for the KD-tree and for the smoothness term.
    - `regularization`: a `Regularization`, a float (smoothness weight, constant), a dict of its fields, or
      `0` for none. The default (`None`: `Regularization()`, thin-plate-like smoothness decaying from 0.1
      to 0.001, no pull) needs no tuning.
    - `max_steps`: the most outer iterations (Levenberg-Marquardt rounds for `Lifted`, alternations for
      `ClosestPoint`).
    - `tol`: convergence tolerance relative to the target's bounding-box diagonal: stop once the smoothness
      weight has reached its final value and two iterations in a row improve the RMS distance by less than
      `0.1 x tol x diag` or move no cage vertex by more than `tol x diag`.
    - `progress`: show a progress bar on a terminal (never when stderr is not a terminal).
    - `throw`: raise `FitError` when the fit diverges or hits NaN (otherwise report it in `result.result`).
    - `callback`: called as `callback(iteration, positions (n_vertices, 3), history)` after every iteration.
    - `evaluator`: a limit evaluator to use instead of `ccjax.LimitEvaluator(mesh)`.
    - `surface`: the scan's triangles when it is a mesh (a `trimesh.Trimesh` or `(vertices, faces)`, in the
      units of `points`), for the method's surface -> scan term (`coverage > 0`): its sites are then pulled to
      their closest points on the triangles, along the triangles' normals, instead of toward their nearest
      target points (which leaves a force along the surface). Unused when `coverage` is 0.

    **Returns:** a `FitResult` (`.positions`, `.correspondences`, `.history`, `.result`, `.message`).

    Raises `InputError` for bad shapes, NaN/Inf or empty targets, `ValueError` for bad options.

    !!! Example
        ```python
        mesh, cage = ccjax.bundled_cage("spot")
        points, _ = ccjax.bundled_scan("spot")
        result = ccjax.fit_cage(mesh, cage, points, ccjax.Lifted(robust="cauchy"))
        ccjax.save_obj("fitted.obj", mesh, result.positions)
        ```
    """
    start = time.perf_counter()
    method = _as_method(method)
    max_steps = check_integer(max_steps, "max_steps", 0, integral_floats=True)
    tol = check_number(tol, "tol", minimum=0.0)
    regularization = Regularization() if regularization is None else resolve_regularization(regularization)
    with CompileTimer() as timer:
        problem = FitProblem(mesh, cage, points, levels=levels, evaluator=evaluator,
                             surface=surface if method.coverage > 0 else None)
        loop = _Loop(problem, method, regularization)
        try:
            fit = loop.run(int(max_steps), tol, progress, throw, callback, start)
        except FitError as error:
            if error.result is not None:
                error.result = _finished(error.result, problem, timer, cage)
            raise
    return _finished(fit, problem, timer, cage)


def _finished(fit: FitResult, problem: FitProblem, timer: CompileTimer, cage) -> FitResult:
    """`fit` with the cage, the start, the compile time and its one stage filled in."""
    stage = FitStage(problem.mesh.n_vertices, problem.mesh.n_faces, fit.rms, fit.max_distance, fit.n_iterations,
                     float(fit.history.time[-1]), timer.seconds, fit.result)
    return dataclasses.replace(fit, mesh=problem.mesh, initial_mesh=problem.mesh,
                               initial_positions=np.array(cage, dtype=np.float64), compile_time=timer.seconds,
                               stages=(stage,))


def _weighted_rms(distances: Float[np.ndarray, " n"], weights: Float[np.ndarray, " n"]) -> float:
    """`sqrt(sum w d^2 / sum w)` (the plain RMS for equal weights)."""
    total = float(np.sum(weights))
    return float(np.sqrt(np.sum(weights * distances**2) / total)) if total > 0 else 0.0


def _as_method(method) -> AbstractFitMethod:
    if isinstance(method, AbstractFitMethod):
        return method
    if isinstance(method, str) and method in METHODS:
        return METHODS[method]()
    raise InputError(f"method must be one of {tuple(METHODS)} or a ccjax.Lifted/ClosestPoint, got {method!r}")


class _Loop:
    """The outer loop shared by all methods (module docs)."""

    def __init__(self, problem: FitProblem, method: AbstractFitMethod, regularization: Regularization):
        self.problem = problem
        self.method = method
        self.regularization = regularization
        self.coverage: CoverageTerms | None = None  # the coverage term at the current cage

    def objective(self, state: FitState, iteration: int) -> float:
        """Robust data energy + regularisation (+ coverage), per target point (units: diagonal^2). Also
        evaluates the coverage term at `state`'s cage for the next iteration."""
        p = self.problem
        smooth, pull = p.term_weights(self.regularization, iteration)
        coverage = 0.0
        if self.method.coverage > 0:
            self.coverage = p.coverage(state.positions, self.method.coverage)
            coverage = self.coverage.energy
        thin = p.thin_plate @ state.positions
        regular = 0.5 * smooth * np.sum(thin**2) + 0.5 * pull * np.sum((state.positions - p.cage) ** 2)
        return float((self.method.data_energy(state) + regular + coverage) / p.n_points)

    def round(self, state: FitState, iteration: int) -> Round:
        """The device data of outer iteration `iteration` (0-based) from `state`."""
        p = self.problem
        smooth, pull = p.term_weights(self.regularization, iteration)
        scales = p.vertex_scales(state.chart, state.uv, state.weights, smooth, pull, self.coverage)
        return Round(
            positions=p.device(state.positions),
            chart=jax.device_put(np.asarray(state.chart, np.int32)),
            uv=p.device(state.uv),
            sqrt_weight=p.device(np.sqrt(state.weights)),
            sqrt_smoothness=p.device(np.sqrt(smooth)),
            sqrt_pull=p.device(np.sqrt(pull)),
            scales=p.device(scales),
            coverage=None if self.coverage is None else self.coverage.data,
        )

    def run(self, max_steps, tol, progress, throw, callback, start) -> FitResult:
        p, method, name = self.problem, self.method, self.method.name
        history = FitHistory()
        bar = Progress(max_steps, f"fit {name}", enabled=progress)
        t0 = time.perf_counter()
        try:
            state = method.init(p)
        except NonFiniteError as error:
            raise FitError(f"fit_cage({name}): {error} for the initial cage") from None
        state = method.reweight(state, p.diagonal)
        loss = self.objective(state, 0)
        self._record(history, loss, state, time.perf_counter() - t0, start, 0)
        result, best = RESULTS.max_iterations, state
        iteration = 0
        quiet_iterations = 0
        try:
            for iteration in range(1, max_steps + 1):
                t0 = time.perf_counter()
                previous = state
                try:
                    state, steps = method.step(p, state, self.round(state, iteration - 1))
                except NonFiniteError:
                    result = RESULTS.fit_nonfinite
                    break
                loss = self.objective(state, iteration - 1)
                moved = float(np.abs(state.positions - previous.positions).max())
                self._record(history, loss, state, time.perf_counter() - t0, start, steps, moved)
                if not (np.isfinite(loss) and np.all(np.isfinite(state.positions))):
                    result = RESULTS.fit_nonfinite
                    break
                if loss > 1e6 * max(history.loss[0], 1e-30) or history.rms[-1] > 10 * p.diagonal:
                    result = RESULTS.fit_diverged
                    break
                best = state
                state = method.reweight(state, p.diagonal)
                bar.update(iteration, loss=loss, rms=history.rms[-1] / p.diagonal)
                if callback is not None:
                    callback(iteration, p.to_data(state.positions), history)
                final_weights = self.regularization.smoothness_at(iteration - 1) <= self.regularization.smoothness
                # The gain is measured with the weights this iteration solved with: with a robust loss, moving
                # away from outliers raises the plain RMS, and that is not a lack of progress.
                gained = _weighted_rms(previous.distances, previous.weights) - _weighted_rms(state.distances,
                                                                                            previous.weights)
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
        feet = p.project(best.positions, best.chart, best.uv, steps=method.newton_steps)
        distances = np.linalg.norm(feet.position - p.targets, axis=1)
        history.finish()
        fit = FitResult(
            positions=p.to_data(best.positions),
            correspondences=Correspondences(feet.chart, feet.uv[:, 0].copy(), feet.uv[:, 1].copy()),
            history=history,
            result=result,
            message=RESULTS[result] if result != RESULTS.successful else "",
            method=name,
            n_iterations=iteration,
            diagonal=p.diagonal,
            weights=best.weights.copy(),
            distances=p.diagonal * distances,
        )
        if throw and result in (RESULTS.fit_nonfinite, RESULTS.fit_diverged):
            raise FitError(f"fit_cage({name}) failed at iteration {iteration}: {fit.message}", fit)
        return fit

    def _record(self, history, loss, state, step_time, start, steps, moved=0.0) -> None:
        d = self.problem.diagonal * state.distances
        history.append(
            loss=loss,
            rms=np.sqrt(np.mean(d**2)) if d.size else 0.0,
            max=d.max() if d.size else 0.0,
            step_time=step_time,
            time=time.perf_counter() - start,
            solver_steps=steps,
            moved=self.problem.diagonal * moved,
        )
