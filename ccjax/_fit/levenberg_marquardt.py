"""`LevenbergMarquardt`: an optimistix least-squares solver whose damping carries over between solves.

It is the Gauss-Newton iteration of optimistix (linearise in forward mode, ask the search for a step size,
query the descent on acceptance, Cauchy termination), composed of `DampedDescent` (damping handed to the
linear solver explicitly) and `CarriedTrustRegion` (starts from a given step size). Its own state records the
search state, so `postprocess` reports the final step size and the number of accepted steps in `sol.stats`
(`"step_size"`, `"num_accepted_steps"`): the next round of a fit starts where this one ended.

Each Jacobian product is a copy of the residual function's linearisation in the compiled solve, so the solver
asks for as few as it can: the trust region's model takes `J dy` from the linear solver when it tracks it
(`DampedDescent.model_step`), and a residual function may return `LinearHints` as its aux to hand the linear
solver what it would otherwise probe for.
"""

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.lax as lax
import jax.numpy as jnp
import jax.tree_util as jtu
import lineax as lx
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int, PyTree

from .descent import DampedDescent
from .linear import AbstractDampedSolver, zeros_of
from .trust_region import CarriedTrustRegion

__all__ = ["LevenbergMarquardt", "LinearHints"]


class _LevenbergMarquardtState(eqx.Module):
    first_step: Bool[Array, ""]
    y_eval: PyTree[Array]
    jac_step: PyTree[Array]  # J (y_eval - y) at f_info: the change of the linearised residuals
    search_state: Any
    f_info: optx.FunctionInfo.ResidualJac
    aux: Any
    descent_state: Any
    terminate: Bool[Array, ""]
    result: optx.RESULTS
    num_accepted_steps: Int[Array, ""]


def _linearise(fn, y, args, tags) -> tuple[optx.FunctionInfo.ResidualJac, Any]:
    residual, linear, aux = jax.linearize(lambda z: fn(z, args), y, has_aux=True)
    jac = lx.FunctionLinearOperator(linear, jax.eval_shape(lambda: y), tags)
    return optx.FunctionInfo.ResidualJac(residual, jac), aux


def _cauchy_converged(rtol: float, atol: float, norm, y, y_diff, f, f_diff) -> Bool[Array, ""]:
    """Both `|y_diff| < atol + rtol |y|` and `|f_diff| < atol + rtol |f|` (in `norm`)."""
    ratio = lambda d, x: jtu.tree_map(lambda di, xi: jnp.abs(di) / (atol + rtol * jnp.abs(xi)), d, x)
    return (norm(ratio(y_diff, y)) < 1) & (norm(ratio(f_diff, f)) < 1)


def _cond(pred: Bool[Array, ""], true_fun, false_fun, *operands):
    """`lax.cond` for pytrees with non-array parts (equal in both branches' outputs)."""
    dynamic, static = eqx.partition(operands, eqx.is_array)

    def branch(fun):
        def run(dynamic):
            out_dynamic, out_static = eqx.partition(fun(*eqx.combine(dynamic, static)), eqx.is_array)
            return out_dynamic, _Static(out_static)

        return run

    out_dynamic, out_static = lax.cond(pred, branch(true_fun), branch(false_fun), dynamic)
    return eqx.combine(out_dynamic, out_static.value)


class _Static(eqx.Module):
    value: Any = eqx.field(static=True)


class LinearHints(eqx.Module):
    """What a residual function may return as its aux (`optimistix.least_squares(..., has_aux=True)`) for
    `LevenbergMarquardt`: `options`, a dict handed to the linear solver of every step taken from that point
    (e.g. `SchurCG`'s `"uv_blocks"`, known in closed form where the residuals are computed)."""

    options: dict[str, Any]


def _linear_options(aux) -> dict[str, Any]:
    return aux.options if isinstance(aux, LinearHints) else {}


class LevenbergMarquardt(optx.AbstractLeastSquaresSolver):
    """Levenberg-Marquardt with an explicit damping and a trust region that starts where the last solve ended.

    Use with `optimistix.least_squares(fn, solver, y0, max_steps=k)`; `sol.stats["step_size"]` is the final
    trust-region step size (the inverse damping) and `sol.stats["num_accepted_steps"]` counts accepted steps
    (the first evaluation included, as optimistix counts them).

    **Arguments:**

    - `linear_solver`: the `AbstractDampedSolver` of each damped step.
    - `initial_step_size`: the trust region's first step size (`1 / damping`).
    - `rtol`, `atol`, `norm`: optimistix's Cauchy termination (both the step and the change of residuals below
      `atol + rtol |.|`).
    """

    rtol: float
    atol: float
    norm: Callable[[PyTree], Float[Array, ""]]
    descent: DampedDescent
    search: CarriedTrustRegion

    def __init__(
        self,
        linear_solver: AbstractDampedSolver,
        initial_step_size: Float[Array, ""] | float = 1.0,
        *,
        rtol: float = 1e-8,
        atol: float = 1e-10,
        norm: Callable[[PyTree], Float[Array, ""]] = optx.rms_norm,
    ):
        self.rtol = rtol
        self.atol = atol
        self.norm = norm
        self.descent = DampedDescent(linear_solver)
        self.search = CarriedTrustRegion(initial_step_size)

    def init(self, fn, y, args, options, f_struct, aux_struct, tags) -> _LevenbergMarquardtState:
        del options, f_struct
        f_info_struct, _ = eqx.filter_eval_shape(_linearise, fn, y, args, tags)
        return _LevenbergMarquardtState(
            first_step=jnp.array(True),
            y_eval=y,
            jac_step=zeros_of(f_info_struct.residual),
            search_state=self.search.init(y, f_info_struct),
            f_info=zeros_of(f_info_struct),
            aux=zeros_of(aux_struct),
            descent_state=self.descent.init(y, f_info_struct, _linear_options(aux_struct)),
            terminate=jnp.array(False),
            result=optx.RESULTS.successful,
            num_accepted_steps=jnp.array(0),
        )

    def step(self, fn, y, args, options, state: _LevenbergMarquardtState, tags):
        del options
        f_eval_info, aux_eval = _linearise(fn, state.y_eval, args, tags)
        # The linearised function's jaxpr is compared by identity: keep the one in the state.
        jac = eqx.combine(
            eqx.filter(f_eval_info.jac, eqx.is_array), eqx.filter(state.f_info.jac, eqx.is_array, inverse=True)
        )
        f_eval_info = eqx.tree_at(lambda f: f.jac, f_eval_info, jac)
        step_size, accept, search_result, search_state = self.search.step(
            state.first_step, y, state.y_eval, state.f_info, f_eval_info, state.search_state, state.jac_step
        )

        def accepted(descent_state):
            descent_state = self.descent.query(state.y_eval, f_eval_info, descent_state, _linear_options(aux_eval))
            y_diff = jtu.tree_map(lambda a, b: a - b, state.y_eval, y)
            f_diff = jtu.tree_map(lambda a, b: a - b, f_eval_info.residual, state.f_info.residual)
            converged = _cauchy_converged(self.rtol, self.atol, self.norm, state.y_eval, y_diff,
                                          f_eval_info.residual, f_diff)
            return state.y_eval, f_eval_info, aux_eval, descent_state, converged

        def rejected(descent_state):
            return y, state.f_info, state.aux, descent_state, jnp.array(False)

        y, f_info, aux, descent_state, terminate = _cond(accept, accepted, rejected, state.descent_state)
        y_descent, jac_step, descent_result = self.descent.model_step(step_size, descent_state)
        result = optx.RESULTS.where(search_result == optx.RESULTS.successful, descent_result, search_result)
        state = _LevenbergMarquardtState(
            first_step=jnp.array(False),
            y_eval=jtu.tree_map(lambda a, b: a + b, y, y_descent),
            jac_step=jac_step,
            search_state=search_state,
            f_info=f_info,
            aux=aux,
            descent_state=descent_state,
            terminate=terminate,
            result=result,
            num_accepted_steps=state.num_accepted_steps + jnp.where(accept, 1, 0),
        )
        return y, state, aux

    def terminate(self, fn, y, args, options, state: _LevenbergMarquardtState, tags):
        return state.terminate, state.result

    def postprocess(self, fn, y, aux, args, options, state: _LevenbergMarquardtState, tags, result):
        stats = {"step_size": state.search_state.step_size, "num_accepted_steps": state.num_accepted_steps}
        return y, aux, stats
