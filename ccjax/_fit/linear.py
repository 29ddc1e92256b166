"""The interface of the fit's linear solvers: damped least squares, with the damping passed explicitly.

Every Gauss-Newton or Levenberg-Marquardt step of a fit solves a linear least-squares problem
`min_x |A x - b|^2 + damping |x|^2` in the preconditioned variables (Marquardt's scaled damping). The
damping `lambda >= 0` is a run-time value (the inverse of the trust-region step size), so it is passed as
`lineax.linear_solve(A, b, solver, options={"damping": lambda})`, never read off the operator: an
`AbstractDampedSolver` solves `(A^T A + lambda I) x = A^T b`, and plain `A x = b` in the least-squares sense
when the option is absent. A solver may also report `stats["jac_solution"]`, the product `A x` it tracked
anyway, so that the trust region's model `|A x - b|` costs no further product (and the compiled solve no
further copy of `A`). The concrete solvers are `CGLS` (`cgls.py`), `SchurCG` (`schur.py`), and `Truncated`,
which gives any lineax solver this interface.
"""

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import lineax as lx
from jaxtyping import Array, Float, PyTree

__all__ = ["AbstractDampedSolver", "Truncated", "as_linear_solver", "zeros_of"]


def zeros_of(structure: PyTree) -> PyTree:
    """Zeros in place of every `jax.ShapeDtypeStruct` of `structure` (other leaves are kept)."""
    return jtu.tree_map(
        lambda s: jnp.zeros(s.shape, s.dtype) if isinstance(s, jax.ShapeDtypeStruct) else s, structure
    )


class AbstractDampedSolver(lx.AbstractLinearSolver):
    """A lineax solver of `min_x |A x - b|^2 + damping |x|^2`, with `damping` from `options["damping"]`.

    Iterative subclasses report success when they stop at their `max_steps` (an inexact step is a valid
    descent step for Gauss-Newton and Levenberg-Marquardt; the trust region handles the rest).
    """


class _Augmented(eqx.Module):
    """`x -> (A x, sqrt(damping) x)`: the rows of a damped least-squares problem."""

    operator: lx.AbstractLinearOperator
    damping: Float[Array, ""]

    def __call__(self, x: PyTree[Array]) -> tuple[PyTree[Array], PyTree[Array]]:
        root = jnp.sqrt(self.damping)
        return self.operator.mv(x), jtu.tree_map(lambda xi: root.astype(xi.dtype) * xi, x)


class Truncated(AbstractDampedSolver):
    """Any lineax solver as an `AbstractDampedSolver`, with hitting its `max_steps` counted as success.

    A damping is applied by solving the augmented system `[A; sqrt(damping) I] x = [b; 0]` with `inner`.

    **Arguments:**

    - `inner`: a lineax solver of least-squares problems (e.g. `lineax.LSMR(...)`,
      `lineax.Normal(lineax.CG(...))`).
    """

    inner: lx.AbstractLinearSolver

    def init(self, operator: lx.AbstractLinearOperator, options: dict[str, Any]):
        damping = options.get("damping")
        inner_options = {key: value for key, value in options.items() if key != "damping"}
        if damping is None:
            return self.inner.init(operator, inner_options), None
        augmented = lx.FunctionLinearOperator(_Augmented(operator, jnp.asarray(damping)), operator.in_structure())
        zeros = zeros_of(operator.in_structure())
        return self.inner.init(augmented, inner_options), zeros

    def compute(self, state, vector: PyTree[Array], options: dict[str, Any]):
        inner_state, zeros = state
        if zeros is not None:
            vector = (vector, zeros)
        inner_options = {key: value for key, value in options.items() if key != "damping"}
        solution, result, stats = self.inner.compute(inner_state, vector, inner_options)
        truncated = result == lx.RESULTS.max_steps_reached
        return solution, lx.RESULTS.where(truncated, lx.RESULTS.successful, result), stats

    def transpose(self, state, options: dict[str, Any]):
        inner_state, zeros = state
        if zeros is not None:
            raise NotImplementedError("Truncated: the transpose of a damped solve is not implemented")
        inner_state, inner_options = self.inner.transpose(inner_state, options)
        return (inner_state, None), inner_options

    def conj(self, state, options: dict[str, Any]):
        inner_state, zeros = state
        inner_state, inner_options = self.inner.conj(inner_state, options)
        return (inner_state, zeros), inner_options

    def assume_full_rank(self) -> bool:
        return self.inner.assume_full_rank()


def as_linear_solver(value: lx.AbstractLinearSolver) -> AbstractDampedSolver:
    """`value` as an `AbstractDampedSolver`: those pass unchanged, other lineax solvers are wrapped in
    `Truncated`. Raises `TypeError` for anything else."""
    if isinstance(value, AbstractDampedSolver):
        return value
    if isinstance(value, lx.AbstractLinearSolver):
        return Truncated(value)
    raise TypeError(f"linear_solver must be a lineax.AbstractLinearSolver, got {value!r}")
