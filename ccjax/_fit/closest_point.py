"""`ClosestPoint`: alternate foot points and a cage solve with the correspondences fixed (ICP-like).

Each outer iteration (a) takes every target's foot point from the previous iteration, (b) solves for the cage
with the correspondences fixed, point-to-plane (default: the error along the surface normal plus 5% of the
tangential error, so the cage cannot slide freely) or point-to-point, by a few Gauss-Newton (or
Levenberg-Marquardt) steps, and (c) finds the foot points on the new surface afresh: `ccjax.project` on the
exact limit surface, started at the nearest sample of a KD-tree over the level-`k` surface.
"""

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float, Int

from .._errors import InputError
from .cgls import CGLS
from .levenberg_marquardt import LevenbergMarquardt
from .linear import AbstractDampedSolver, as_linear_solver
from .method import AbstractFitMethod, FitState
from .problem import FitProblem, finite
from .residuals import TANGENT_WEIGHT, FitConstants, Round, cage_residuals, plane
from .schur import SchurCG

__all__ = ["ClosestPoint", "RESIDUALS", "SOLVERS"]

RESIDUALS = ("plane", "point")
SOLVERS = ("gauss_newton", "levenberg_marquardt")


class ClosestPoint(AbstractFitMethod):
    """Alternating foot points and a Gauss-Newton cage solve (module docs).

    **Arguments:**

    - `residual`: `"plane"` (point-to-plane, the default) or `"point"` (point-to-point).
    - `robust`, `robust_scale`, `coverage`: as for `Lifted`.
    - `solver_steps`: optimistix solver steps per iteration (the cage problem is linear: 2 suffice).
    - `newton_steps`: the most Newton steps of each foot-point projection (`ccjax.project`'s `steps`).
    - `solver`: `"gauss_newton"` (default), `"levenberg_marquardt"` (damping carried between iterations) or
      any optimistix least-squares solver.
    - `linear_solver`: the inner solver of the named solvers (default `CGLS()`, matrix free); other lineax
      solvers are wrapped so that their `max_steps` counts as an inexact step.
    """

    name: ClassVar[str] = "closest_point"
    residual: str = "plane"
    robust: str | None = None
    robust_scale: float | None = None
    coverage: float = 0.0
    solver_steps: int = 2
    newton_steps: int = 5
    solver: str | optx.AbstractLeastSquaresSolver = "gauss_newton"
    linear_solver: AbstractDampedSolver = eqx.field(default=CGLS(), converter=as_linear_solver)

    def __check_init__(self):
        if self.residual not in RESIDUALS:
            raise InputError(f"residual must be one of {RESIDUALS}, got {self.residual!r}")
        if isinstance(self.solver, str) and self.solver not in SOLVERS:
            raise InputError(f"solver must be one of {SOLVERS} or an optimistix solver, got {self.solver!r}")
        if not isinstance(self.solver, (str, optx.AbstractLeastSquaresSolver)):
            raise TypeError(f"solver must be an optimistix least-squares solver or a name, got {self.solver!r}")
        if isinstance(self.linear_solver, SchurCG):
            raise InputError("SchurCG solves the lifted fit's (cage, uv) steps; ClosestPoint solves for the cage only")

    def step(self, problem: FitProblem, state: FitState, data: Round) -> tuple[FitState, int]:
        """One alternation: the cage solve at fixed foot points, then foot points afresh."""
        normal = np.cross(state.du, state.dv)
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-30)
        tangent = TANGENT_WEIGHT if self.residual == "plane" else 1.0
        positions, steps, step_size = _closest_point_solve(
            self._solver(state.step_size), self.solver_steps, problem.constants, data, problem.device(normal),
            problem.device(np.sqrt(tangent)),
        )
        positions = finite(positions)
        feet = problem.closest_points(positions, self.newton_steps)
        distances = np.linalg.norm(feet.position - problem.targets, axis=1)
        if step_size is not None:
            state = state._replace(step_size=float(np.clip(float(step_size), 1e-4, 1e4)))
        state = state._replace(positions=positions, chart=feet.chart, uv=feet.uv, du=feet.du, dv=feet.dv,
                               distances=distances)
        return state, int(steps)

    def _solver(self, step_size: float) -> optx.AbstractLeastSquaresSolver:
        if self.solver == "gauss_newton":
            return optx.GaussNewton(rtol=1e-8, atol=1e-10, norm=optx.rms_norm, linear_solver=self.linear_solver)
        if self.solver == "levenberg_marquardt":
            return LevenbergMarquardt(self.linear_solver, jnp.asarray(step_size))
        return self.solver


@eqx.filter_jit
def _closest_point_solve(
    solver: optx.AbstractLeastSquaresSolver,
    max_steps: int,
    constants: FitConstants,
    data: Round,
    normal: Float[Array, "n 3"],
    sqrt_tangent: Float[Array, ""],
) -> tuple[Float[Array, "V 3"], Int[Array, ""], Float[Array, ""] | None]:
    """`max_steps` solver steps for the cage at fixed foot points; returns the cage, the accepted steps and
    the final trust-region step size (`None` for solvers that do not report one)."""

    def residuals(zP, _):
        P = data.positions + data.scales[:, None] * zP
        d = constants.evaluator(P, data.chart, data.uv[:, 0], data.uv[:, 1]) - constants.targets
        return data.sqrt_weight[:, None] * plane(d, normal, sqrt_tangent), *cage_residuals(constants, data, P)

    sol = optx.least_squares(residuals, solver, jnp.zeros_like(data.positions), max_steps=max_steps, throw=False)
    steps = sol.stats.get("num_accepted_steps", sol.stats["num_steps"])
    return data.positions + data.scales[:, None] * sol.value, steps, sol.stats.get("step_size")
