"""`DampedDescent`: the Levenberg-Marquardt step, with its damping handed to the linear solver explicitly.

An optimistix descent turns the step size chosen by a search into a step. Here the step size `s` of the trust
region is Levenberg-Marquardt's inverse damping, `lambda = 1 / s` (as `optimistix.DampedNewtonDescent`), and
the step is `-x` with `x` solving `min |J x - r|^2 + lambda |x|^2`: the Jacobian and the residuals go to an
`AbstractDampedSolver` unchanged and `lambda` goes as `options["damping"]`, so a solver that eliminates part
of the unknowns (`SchurCG`) knows the damping without guessing it from the operator.
"""

from typing import Any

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
    linear_options: dict[str, Any]


class DampedDescent(optx.AbstractDescent):
    """Levenberg-Marquardt descent `-(J^T J + lambda I)^{-1} J^T r` with `lambda = 1 / step_size`.

    **Arguments:**

    - `linear_solver`: the `AbstractDampedSolver` (`CGLS`, `SchurCG`, `Truncated(...)`) that solves each
      damped step; it receives the damping as `options["damping"]`, with the `linear_options` given to
      `query` (e.g. `SchurCG`'s `"uv_blocks"`).
    """

    linear_solver: AbstractDampedSolver

    def init(
        self,
        y: PyTree[Array],
        f_info_struct: optx.FunctionInfo.ResidualJac,
        linear_options_struct: dict[str, Any] | None = None,
    ) -> _DampedDescentState:
        """The state before the first `query`; `linear_options_struct` is the structure of the `linear_options`
        that `query` will be given (the state keeps one structure)."""
        del y
        return _DampedDescentState(zeros_of(f_info_struct), zeros_of(dict(linear_options_struct or {})))

    def query(
        self,
        y: PyTree[Array],
        f_info: optx.FunctionInfo.ResidualJac,
        state: _DampedDescentState,
        linear_options: dict[str, Any] | None = None,
    ) -> _DampedDescentState:
        del y, state
        return _DampedDescentState(f_info, {} if linear_options is None else dict(linear_options))

    def step(self, step_size: Float[Array, ""], state: _DampedDescentState) -> tuple[PyTree[Array], optx.RESULTS]:
        """The step `(y_diff, result)` for trust-region step size `step_size` (damping `1 / step_size`)."""
        y_diff, _, result = self.model_step(step_size, state)
        return y_diff, result

    def model_step(
        self, step_size: Float[Array, ""], state: _DampedDescentState
    ) -> tuple[PyTree[Array], PyTree[Array], optx.RESULTS]:
        """`(y_diff, J y_diff, result)`: the step and its image under the Jacobian (the change of the
        linearised residuals, reported by the linear solver when it tracks it, else one more product)."""
        positive = step_size > jnp.finfo(step_size.dtype).eps
        damping = jnp.where(positive, 1 / jnp.where(positive, step_size, 1), jnp.finfo(step_size.dtype).max)
        f_info = state.f_info
        options = {**state.linear_options, "damping": damping}
        solution = lx.linear_solve(f_info.jac, f_info.residual, self.linear_solver, options=options, throw=False)
        y_diff = jtu.tree_map(jnp.negative, solution.value)
        if "jac_solution" in solution.stats:
            jac_y_diff = jtu.tree_map(jnp.negative, solution.stats["jac_solution"])
        else:
            jac_y_diff = f_info.jac.mv(y_diff)
        return y_diff, jac_y_diff, optx.RESULTS.promote(solution.result)
