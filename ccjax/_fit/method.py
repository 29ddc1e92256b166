"""`AbstractFitMethod`: the interface of a fitting method, and the `FitState` its iterations advance.

A method (`Lifted`, `ClosestPoint`) holds its own options and its own jitted solve; the outer loop shared by
all methods (`fit.py`: regularisation schedule, robust weights, history, stopping rules, failures, best so
far) calls `init` once and `step` once per outer iteration. The options every method has (the robust loss,
the coverage term, the most Newton steps of each foot-point projection, solver steps and linear solver of the
cage solve) are abstract fields checked here; each concrete method declares them with its own defaults.
"""

import abc
from typing import ClassVar, NamedTuple

import equinox as eqx
import lineax as lx
import numpy as np
from jaxtyping import Float, Int
from scipy.spatial import cKDTree

from .._errors import InputError
from .._inputs import check_integer, check_number
from .problem import FitProblem
from .residuals import ROBUST_LOSSES, Round, robust_scale, robust_weights

__all__ = ["NEIGHBOURS", "AbstractFitMethod", "FitState"]

NEIGHBOURS = 12
"""How many nearest target points a target's robust residual is compared with (`AbstractFitMethod.reweight`)."""


class FitState(NamedTuple):
    """Where a fit stands after an outer iteration (host numpy, normalised coordinates).

    - `positions`: `(V, 3)` the cage.
    - `chart`, `uv`: `(n,)`, `(n, 2)` the foot point of every target; `du`, `dv`: `(n, 3)` the surface
      tangents there; `distances`: `(n,)` target-to-foot-point distances.
    - `weights`: `(n,)` robust weights of the targets; `scale`: the robust loss's scale (`None` without one).
    - `step_size`: the trust-region step size (inverse Levenberg-Marquardt damping) carried to the next
      solve.
    - `neighbours`: `(n, k)` indices of every target's `k` nearest other targets (robust fits only).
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
    neighbours: Int[np.ndarray, "n k"] | None = None


class AbstractFitMethod(eqx.Module):
    """A way to fit a cage: its options and `step`, one outer iteration (module docs).

    Abstract fields (declared by every method): `robust` (`None`, `"huber"` or `"cauchy"`), `robust_scale`
    (the loss's scale in data units, or `None` for the estimate of `reweight`, re-estimated every
    iteration), `coverage` (weight of the surface -> scan term, `0` for none), `newton_steps` (the most
    Newton steps of each `ccjax.project` call finding foot points), `solver_steps` (optimistix solver steps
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
        """The state at the starting cage: every target's foot point found afresh (`ccjax.project` from its
        nearest surface sample)."""
        feet = problem.closest_points(problem.cage, self.newton_steps)
        distances = np.linalg.norm(feet.position - problem.targets, axis=1)
        neighbours = None if self.robust is None else target_neighbours(problem.targets, NEIGHBOURS)
        return FitState(problem.cage, feet.chart, feet.uv, feet.du, feet.dv, distances, np.ones(problem.n_points),
                        neighbours=neighbours)

    @abc.abstractmethod
    def step(self, problem: FitProblem, state: FitState, data: Round) -> tuple[FitState, int]:
        """One outer iteration from `state`, whose device data (weights, scales, regularisation) are `data`.

        **Returns:** `(state, accepted_solver_steps)`; the new state's `weights` and `scale` are `state`'s
        (the loop refreshes them). Raises `NonFiniteError` when the cage or its surface becomes NaN or Inf.
        """

    def reweight(self, state: FitState, diagonal: float) -> FitState:
        """`state` with its robust weights and scale recomputed from its distances.

        The robust loss is applied to each target's *excess* distance: its distance beyond the median
        distance of its `NEIGHBOURS` nearest targets (`local_excess`). A gross outlier stands far off a
        surface its neighbours lie on; a target that the surface has not reached yet (a poor start, a part
        still moving in) lies as far off as its neighbours. Weighing distances themselves against one global
        scale cannot tell the two apart: early on, a scale large enough for the unreached parts lets outliers
        pull the surface into flaps that later hold it; later, a scale fitted to the close parts treats the
        unreached ones as outliers, and the fit stops short of them. The estimated scale (no `robust_scale`
        given) is `2.5 x 1.4826 x` the median of `|distance - neighbours' median|`, at least 0.05% of the
        diagonal.
        """
        if self.robust is None:
            return state._replace(weights=np.ones_like(state.distances), scale=None)
        excess, spread = local_excess(state.distances, state.neighbours)
        scale = self.robust_scale / diagonal if self.robust_scale is not None else robust_scale(spread, 5e-4)
        return state._replace(weights=robust_weights(excess, self.robust, scale), scale=scale)

    def data_energy(self, state: FitState) -> float:
        """The data energy `0.5 sum w distance^2` of `state` with its weights (least squares: all 1), the
        energy that the iteration with these weights decreases."""
        if self.robust is None:
            return float(0.5 * np.sum(state.distances**2))
        return float(0.5 * np.sum(state.weights * state.distances**2))


def target_neighbours(targets: Float[np.ndarray, "n 3"], k: int) -> Int[np.ndarray, "n k"] | None:
    """Indices of the `k` nearest other targets of every target that lie within twice the median distance of
    a target to its `k`-th neighbour; `n` (no neighbour) in place of farther ones. `None` for one target."""
    n = len(targets)
    k = min(k, n - 1)
    if k < 1:
        return None
    gaps, index = cKDTree(targets).query(targets, k + 1)
    gaps, index = gaps[:, 1:], index[:, 1:]
    return np.where(gaps <= 2.0 * np.median(gaps[:, -1]), index, n).astype(np.int64)


def local_excess(
    distances: Float[np.ndarray, " n"], neighbours: Int[np.ndarray, "n k"] | None
) -> tuple[Float[np.ndarray, " n"], Float[np.ndarray, " n"]]:
    """`(max(d - m, 0), |d - m|)` for `m` the median distance of each target's neighbours (`target_neighbours`),
    a missing neighbour counting as distance 0 (so that isolated targets are weighed by their own distance);
    `m` is the median of all distances without neighbours."""
    if neighbours is None:
        local = np.median(distances)
    else:
        local = np.median(np.append(distances, 0.0)[neighbours], axis=1)
    offset = distances - local
    return np.maximum(offset, 0.0), np.abs(offset)
