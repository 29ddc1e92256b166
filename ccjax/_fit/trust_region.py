"""`CarriedTrustRegion`: a classical trust region with Levenberg-Marquardt's usual cutoffs and a given start.

A fit solves its least-squares problem in rounds of a few solver steps (the correspondences are re-walked and
the weights refreshed in between), so the damping reached at the end of one round should start the next: the
search starts from `initial_step_size` (a pytree leaf, so a new value does not recompile) and its final step
size is reported by the solver (`LevenbergMarquardt`'s `stats["step_size"]`).

The update is the classical one: with `ratio = actual / predicted reduction` of the Gauss-Newton model
`0.5 |J dy + r|^2`, a step is accepted when `ratio >= low_cutoff`; the step size is multiplied by
`high_constant` when `ratio > high_cutoff` and by `low_constant` when the step is rejected. optimistix's
defaults (`0.99`, `3.5`) widen the region only when the model predicts the reduction to within 1%, which keeps
Levenberg-Marquardt's damping near its start and makes the end game converge linearly; the usual `0.75`, `2`
let it fall.
"""

import functools as ft

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import optimistix as optx
from jaxtyping import Array, Bool, Float, PyTree

from .._errors import InputError

__all__ = ["CarriedTrustRegion"]


class _CarriedTrustRegionState(eqx.Module):
    step_size: Float[Array, ""]


def _sum_squares(tree: PyTree[Array]) -> Float[Array, ""]:
    leaves = jtu.tree_leaves(tree)
    return ft.reduce(
        jnp.add, [jnp.dot(x.reshape(-1), x.reshape(-1), precision=jax.lax.Precision.HIGHEST) for x in leaves]
    )


class CarriedTrustRegion(optx.AbstractSearch):
    """A classical trust region on the Gauss-Newton model that starts at `initial_step_size` (module docs).

    **Arguments:**

    - `initial_step_size`: the step size of the first step (Levenberg-Marquardt's inverse damping); pass the
      previous round's final step size to carry the damping over.
    - `high_cutoff`, `low_cutoff`: the ratio above which the step size grows, below which a step is rejected.
    - `high_constant`, `low_constant`: the factors applied to the step size in those two cases.
    """

    initial_step_size: Float[Array, ""] | float = 1.0
    high_cutoff: float = 0.75
    low_cutoff: float = 0.01
    high_constant: float = 2.0
    low_constant: float = 0.25

    def __check_init__(self):
        if not 0 <= self.low_cutoff <= self.high_cutoff:
            raise InputError(f"need 0 <= low_cutoff <= high_cutoff, got {self.low_cutoff}, {self.high_cutoff}")
        if not (0 < self.low_constant <= 1 <= self.high_constant):
            raise InputError(
                f"need 0 < low_constant <= 1 <= high_constant, got {self.low_constant}, {self.high_constant}"
            )

    def init(self, y: PyTree[Array], f_info_struct: optx.FunctionInfo.ResidualJac) -> _CarriedTrustRegionState:
        del y, f_info_struct
        return _CarriedTrustRegionState(jnp.asarray(self.initial_step_size, dtype=float))

    def step(
        self,
        first_step: Bool[Array, ""],
        y: PyTree[Array],
        y_eval: PyTree[Array],
        f_info: optx.FunctionInfo.ResidualJac,
        f_eval_info: optx.FunctionInfo.ResidualJac,
        state: _CarriedTrustRegionState,
    ) -> tuple[Float[Array, ""], Bool[Array, ""], optx.RESULTS, _CarriedTrustRegionState]:
        """`(step_size, accept, result, state)` after evaluating the step from `y` to `y_eval`."""
        y_diff = jtu.tree_map(lambda a, b: a - b, y_eval, y)
        residual = f_info.residual
        model = jtu.tree_map(lambda a, b: a + b, f_info.jac.mv(y_diff), residual)
        predicted = 0.5 * (_sum_squares(model) - _sum_squares(residual))  # negative for a descent step
        actual = f_eval_info.as_min() - f_info.as_min()
        accept = (actual <= self.low_cutoff * predicted) | first_step
        good = (actual < self.high_cutoff * predicted) & (predicted < 0) & ~first_step
        factor = jnp.where(accept, jnp.where(good, self.high_constant, 1), self.low_constant)
        step_size = factor * state.step_size
        return step_size, accept, optx.RESULTS.successful, _CarriedTrustRegionState(step_size)
