"""Matrix-free lineax solvers for the (damped) Gauss-Newton steps of cage fits.

`CGLS` is conjugate gradients on the normal equations `A^T A x = A^T b`, run with one `A` and one `A^T`
product per iteration (never forming `A^T A`, never materialising `A`): a truncated-Newton inner solver. It
stops at `rtol` relative normal-equation residual or after `max_steps`, and reports success either way (an
inexact step is a valid descent step for Gauss-Newton and Levenberg-Marquardt; the outer solver's trust
region handles the rest). Preconditioning is done by the fit itself, as a change of variables (Jacobi per
cage vertex, the exact inverse square root of each point's 2x2 `(u, v)` block), so the damping of
Levenberg-Marquardt acts in those scaled variables (Marquardt's scaling).

`Truncated(inner)` wraps any lineax solver (e.g. `lineax.LSMR`, `lineax.Normal(lineax.CG(...))`) so that
reaching its `max_steps` counts as success instead of stopping the optimistix solve.
"""

from typing import Any

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import lineax as lx

__all__ = ["CGLS", "Truncated"]


def _dot(a, b):
    return sum(jnp.vdot(x, y) for x, y in zip(jtu.tree_leaves(a), jtu.tree_leaves(b)))


def _axpy(alpha, x, y):
    return jtu.tree_map(lambda xi, yi: alpha * xi + yi, x, y)


class CGLS(lx.AbstractLinearSolver):
    """Least-squares conjugate gradients (CGLS / CGNR), matrix free.

    **Arguments:**

    - `rtol`: stop when `|A^T r| <= rtol |A^T b|`.
    - `max_steps`: the most iterations (each one `A` product and one `A^T` product).
    """

    rtol: float = 1e-3
    max_steps: int = 50

    def init(self, operator: lx.AbstractLinearOperator, options: dict[str, Any]):
        del options
        return lx.linearise(operator)

    def compute(self, state, vector, options):
        del options
        operator = state
        transpose = operator.transpose()
        x0 = jtu.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), operator.in_structure())
        r0 = vector
        s0 = transpose.mv(r0)
        gamma0 = _dot(s0, s0)
        threshold = (self.rtol**2) * gamma0
        tiny = jnp.finfo(gamma0.dtype).tiny

        def cond(carry):
            _, _, _, _, gamma, step = carry
            return (step < self.max_steps) & (gamma > threshold) & (gamma > tiny) & jnp.isfinite(gamma)

        def body(carry):
            x, r, s, p, gamma, step = carry
            q = operator.mv(p)
            qq = _dot(q, q)
            alpha = jnp.where(qq > 0, gamma / jnp.where(qq > 0, qq, 1.0), 0.0)
            x = _axpy(alpha, p, x)
            r = _axpy(-alpha, q, r)
            s = transpose.mv(r)
            gamma_new = _dot(s, s)
            beta = gamma_new / jnp.where(gamma > 0, gamma, 1.0)
            p = _axpy(beta, p, s)
            return x, r, s, p, gamma_new, step + 1

        x, _, _, _, gamma, steps = jax.lax.while_loop(cond, body, (x0, r0, s0, s0, gamma0, jnp.array(0)))
        finite = jnp.isfinite(gamma) & jnp.isfinite(gamma0)
        result = lx.RESULTS.where(finite, lx.RESULTS.successful, lx.RESULTS.singular)
        return x, result, {"num_steps": steps, "max_steps": self.max_steps}

    def transpose(self, state, options):
        return state.transpose(), options

    def conj(self, state, options):
        return lx.conj(state), options

    def assume_full_rank(self) -> bool:
        return False


class Truncated(lx.AbstractLinearSolver):
    """Wraps an iterative lineax solver so that hitting its `max_steps` counts as a (truncated) success."""

    inner: lx.AbstractLinearSolver

    def init(self, operator, options):
        return self.inner.init(operator, options)

    def compute(self, state, vector, options):
        solution, result, stats = self.inner.compute(state, vector, options)
        truncated = result == lx.RESULTS.max_steps_reached
        result = lx.RESULTS.where(truncated, lx.RESULTS.successful, result)
        return solution, result, stats

    def transpose(self, state, options):
        return self.inner.transpose(state, options)

    def conj(self, state, options):
        return self.inner.conj(state, options)

    def assume_full_rank(self) -> bool:
        return self.inner.assume_full_rank()


def as_linear_solver(value) -> lx.AbstractLinearSolver:
    """The inner linear solver: a `CGLS` by default, any lineax solver wrapped in `Truncated`."""
    if value is None:
        return CGLS()
    if isinstance(value, (CGLS, Truncated)):
        return value
    if isinstance(value, lx.AbstractLinearSolver):
        return Truncated(value)
    raise TypeError(f"linear_solver must be a lineax.AbstractLinearSolver, got {value!r}")

