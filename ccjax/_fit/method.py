"""`AbstractFitMethod`: the interface of a fitting method, and the `FitState` its iterations advance.

A method (`Lifted`, `ClosestPoint`) holds its own options and its own jitted solve; the outer loop shared by
all methods (`fit.py`: regularisation schedule, robust weights, history, stopping rules, failures, best so
far) calls `init` once and `step` once per outer iteration. The options every method has (the robust loss,
the coverage term, Newton steps of the foot points, solver steps and linear solver of the cage solve) are
abstract fields checked here; each concrete method declares them with its own defaults.
"""

import abc
from typing import ClassVar, NamedTuple

import equinox as eqx
import lineax as lx
import numpy as np
from jaxtyping import Float, Int

from .._errors import InputError
from .._inputs import check_integer, check_number
from .problem import FitProblem
from .residuals import ROBUST_LOSSES, Round, robust_objective, robust_scale, robust_weights

__all__ = ["SCALE_SHRINK", "AbstractFitMethod", "FitState"]

SCALE_SHRINK = 2.0
"""Largest factor by which an estimated robust scale shrinks from one iteration to the next."""


class FitState(NamedTuple):
    """Where a fit stands after an outer iteration (host numpy, normalised coordinates).

    - `positions`: `(V, 3)` the cage.
    - `chart`, `uv`: `(n,)`, `(n, 2)` the foot point of every target; `du`, `dv`: `(n, 3)` the surface
      tangents there; `distances`: `(n,)` target-to-foot-point distances.
    - `weights`: `(n,)` robust weights of the targets; `scale`: the robust loss's scale (`None` without one).
    - `step_size`: the trust-region step size (inverse Levenberg-Marquardt damping) carried to the next
      solve.
    - `scale_settled`: whether the robust scale has reached its estimate (`AbstractFitMethod.reweight`).
    """

    positions: Float[np.ndarray, "V 3"]
    chart: Int[np.ndarray, " n"]
    uv: Float[np.ndarray, "n 2"]
    du: Float[np.ndarray, "n 3"]
    dv: Float[np.ndarray, "n 3"]
    distances: Float[np.ndarray, " n"]
    weights: Float[np.ndarray, " n"]
    scale: float | None = None
    step_size: float = 1.0
    scale_settled: bool = True


class AbstractFitMethod(eqx.Module):
    """A way to fit a cage: its options and `step`, one outer iteration (module docs).

    Abstract fields (declared by every method): `robust` (`None`, `"huber"` or `"cauchy"`), `robust_scale`
    (the loss's scale in data units, or `None` for `2.5 x 1.4826 x median distance`, re-estimated every
    iteration, at least 0.05% of the diagonal), `coverage` (weight of the surface -> scan term, `0` for
    none), `newton_steps` (Newton steps refining each foot point), `solver_steps` (optimistix solver steps
    per outer iteration), `linear_solver` (the inner lineax solver).
    """

    name: ClassVar[str]
    robust: eqx.AbstractVar[str | None]
    robust_scale: eqx.AbstractVar[float | None]
    coverage: eqx.AbstractVar[float]
    newton_steps: eqx.AbstractVar[int]
    solver_steps: eqx.AbstractVar[int]
    linear_solver: eqx.AbstractVar[lx.AbstractLinearSolver]

    def __check_init__(self):
        if not isinstance(self.robust, (str, type(None))) or self.robust not in ROBUST_LOSSES:
            raise InputError(f"robust must be one of {ROBUST_LOSSES}, got {self.robust!r}")
        if self.robust_scale is not None:
            check_number(self.robust_scale, "robust_scale", minimum=0.0, strict_minimum=True)
        check_number(self.coverage, "coverage", minimum=0.0)
        check_integer(self.newton_steps, "newton_steps", 1, integral_floats=True)
        check_integer(self.solver_steps, "solver_steps", 1, integral_floats=True)

    def init(self, problem: FitProblem) -> FitState:
        """The state at the starting cage: every target's foot point found afresh (KD-tree, then Newton)."""
        feet = problem.closest_points(problem.cage, self.newton_steps)
        distances = np.linalg.norm(feet.position - problem.targets, axis=1)
        return FitState(problem.cage, feet.chart, feet.uv, feet.du, feet.dv, distances, np.ones(problem.n_points))

    @abc.abstractmethod
    def step(self, problem: FitProblem, state: FitState, data: Round) -> tuple[FitState, int]:
        """One outer iteration from `state`, whose device data (weights, scales, regularisation) are `data`.

        **Returns:** `(state, accepted_solver_steps)`; the new state's `weights` and `scale` are `state`'s
        (the loop refreshes them). Raises `NonFiniteError` when the cage or its surface becomes NaN or Inf.
        """

    def reweight(self, state: FitState, diagonal: float) -> FitState:
        """`state` with its robust weights and scale recomputed from its distances.

        An estimated scale (no `robust_scale` given) shrinks by at most `SCALE_SHRINK` per iteration
        (graduated, as in graduated non-convexity): after the first iterations of a poor start the median
        distance drops at once, and a scale following it would weigh the targets that the surface has not
        reached yet as outliers, so that the fit stops short of them. `scale_settled` says whether the scale
        has caught up with its estimate (the convergence test waits for it).
        """
        if self.robust is None:
            return state._replace(weights=np.ones_like(state.distances), scale=None, scale_settled=True)
        if self.robust_scale is not None:
            scale, settled = self.robust_scale / diagonal, True
        else:
            estimate = robust_scale(state.distances, 5e-4)
            scale = estimate if state.scale is None else max(estimate, state.scale / SCALE_SHRINK)
            settled = scale == estimate
        return state._replace(weights=robust_weights(state.distances, self.robust, scale), scale=scale,
                              scale_settled=settled)

    def data_energy(self, state: FitState) -> float:
        """The robust data energy `sum rho(distance)` of `state` (least squares: `0.5 sum distance^2`)."""
        if self.robust is None:
            return float(0.5 * np.sum(state.distances**2))
        return float(np.sum(robust_objective(state.distances, self.robust, state.scale)))
