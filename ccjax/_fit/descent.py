"""`DampedDescent`: the Levenberg-Marquardt step, with its damping handed to the linear solver explicitly.

An optimistix descent turns the step size chosen by a search into a step. Here the step size `s` of the trust
region is Levenberg-Marquardt's inverse damping, `lambda = 1 / s` (as `optimistix.DampedNewtonDescent`), and
the step is `-x` with `x` solving `min |J x - r|^2 + lambda |x|^2`: the Jacobian and the residuals go to an
`AbstractDampedSolver` unchanged and `lambda` goes as `options["damping"]`, so a solver that eliminates part
of the unknowns (`SchurCG`) knows the damping without guessing it from the operator.
"""

import equinox as eqx
import jax.numpy as jnp
import jax.tree_util as jtu
import lineax as lx
import optimistix as optx
from jaxtyping import Array, Float, PyTree

from .linear import AbstractDampedSolver, zeros_of

__all__ = ["DampedDescent"]


class _DampedDescentState(eqx.Module):
    f_info: optx.FunctionInfo.ResidualJac


class DampedDescent(optx.AbstractDescent):
    """Levenberg-Marquardt descent `-(J^T J + lambda I)^{-1} J^T r` with `lambda = 1 / step_size`.

    **Arguments:**

    - `linear_solver`: the `AbstractDampedSolver` (`CGLS`, `SchurCG`, `Truncated(...)`) that solves each
      damped step; it receives the damping as `options["damping"]`.
    """

    linear_solver: AbstractDampedSolver

    def init(self, y: PyTree[Array], f_info_struct: optx.FunctionInfo.ResidualJac) -> _DampedDescentState:
        del y
        return _DampedDescentState(zeros_of(f_info_struct))

    def query(
        self, y: PyTree[Array], f_info: optx.FunctionInfo.ResidualJac, state: _DampedDescentState
    ) -> _DampedDescentState:
        del y, state
        return _DampedDescentState(f_info)

    def step(self, step_size: Float[Array, ""], state: _DampedDescentState) -> tuple[PyTree[Array], optx.RESULTS]:
        """The step `(y_diff, result)` for trust-region step size `step_size` (damping `1 / step_size`)."""
        positive = step_size > jnp.finfo(step_size.dtype).eps
        damping = jnp.where(positive, 1 / jnp.where(positive, step_size, 1), jnp.finfo(step_size.dtype).max)
        f_info = state.f_info
        solution = lx.linear_solve(
            f_info.jac, f_info.residual, self.linear_solver, options={"damping": damping}, throw=False
        )
        return jtu.tree_map(jnp.negative, solution.value), optx.RESULTS.promote(solution.result)

