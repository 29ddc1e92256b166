"""`CGLS`: conjugate gradients on the (damped) normal equations, matrix free.

CGLS solves `(A^T A + damping I) x = A^T b` with one `A` and one `A^T` product per iteration, never forming
`A^T A` nor materialising `A`: a truncated-Newton inner solver. It stops at `rtol` relative normal-equation
residual or after `max_steps`, and reports success either way. Preconditioning is done by the fit itself, as a
change of variables (Jacobi per cage vertex), so the damping acts in those scaled variables (Marquardt's
scaling).
"""

from typing import Any

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import lineax as lx
from jaxtyping import Array, PyTree

from .linear import AbstractDampedSolver, zeros_of

__all__ = ["CGLS"]


def _dot(a: PyTree[Array], b: PyTree[Array]) -> Array:
    return sum(jnp.vdot(x, y) for x, y in zip(jtu.tree_leaves(a), jtu.tree_leaves(b)))


def _axpy(alpha: Array, x: PyTree[Array], y: PyTree[Array]) -> PyTree[Array]:
    return jtu.tree_map(lambda xi, yi: alpha * xi + yi, x, y)


class CGLS(AbstractDampedSolver):
    """Least-squares conjugate gradients (CGLS / CGNR), matrix free, with an optional damping.

    Solves `min_x |A x - b|^2 + damping |x|^2` for any lineax operator `A` (pytrees in and out), with
    `damping` from `options["damping"]` (none when absent). `stats["jac_solution"]` is `A x` (from the
    tracked residual `b - A x`).

    **Arguments:**

    - `rtol`: stop when `|A^T r - damping x| <= rtol |A^T b|`.
    - `max_steps`: the most iterations (each one `A` product and one `A^T` product).
    """

    rtol: float = 1e-3
    max_steps: int = 50

    def init(self, operator: lx.AbstractLinearOperator, options: dict[str, Any]):
        del options
        return lx.linearise(operator)

    def compute(self, state, vector: PyTree[Array], options: dict[str, Any]):
        operator = state
        transpose = operator.transpose()
        damping = options.get("damping")
        x0 = zeros_of(operator.in_structure())
        dtype = jtu.tree_leaves(x0)[0].dtype
        one, zero = jnp.ones((), dtype), jnp.zeros((), dtype)
        tiny = jnp.finfo(dtype).tiny
        lam = None if damping is None else jnp.asarray(damping, dtype)

        # One `A^T` and one `A` product site (the loop body starts with `s = A^T r`): halves compile time.
        def body(carry):
            x, r, p, gamma_prev, gamma0, step, _ = carry
            s = transpose.mv(r)
            if lam is not None:  # gradient of the damped problem: A^T r - damping x
                s = _axpy(-lam, x, s)
            gamma = _dot(s, s)
            first = step == 0
            gamma0 = jnp.where(first, gamma, gamma0)
            done = (gamma <= (self.rtol**2) * gamma0) | (gamma <= tiny) | ~jnp.isfinite(gamma)
            beta = jnp.where(first, zero, gamma / jnp.where(gamma_prev > 0, gamma_prev, one))
            p = _axpy(beta, p, s)
            q = operator.mv(p)
            qq = _dot(q, q) if lam is None else _dot(q, q) + lam * _dot(p, p)
            alpha = jnp.where(done | ~(qq > 0), zero, gamma / jnp.where(qq > 0, qq, one))
            x = _axpy(alpha, p, x)
            r = _axpy(-alpha, q, r)
            return x, r, p, gamma, gamma0, step + 1, done

        def cond(carry):
            *_, step, done = carry
            return (step < self.max_steps) & ~done

        carry = (x0, vector, x0, one, one, jnp.array(0), jnp.array(False))
        x, r, _, gamma, gamma0, steps, _ = jax.lax.while_loop(cond, body, carry)
        finite = jnp.isfinite(gamma) & jnp.isfinite(gamma0)
        result = lx.RESULTS.where(finite, lx.RESULTS.successful, lx.RESULTS.singular)
        jac_solution = jtu.tree_map(jnp.subtract, vector, r)  # A x = b - r, tracked by the iteration
        return x, result, {"num_steps": steps, "max_steps": self.max_steps, "jac_solution": jac_solution}

    def transpose(self, state, options: dict[str, Any]):
        if options.get("damping") is not None:
            raise NotImplementedError("CGLS: the transpose of a damped solve is not implemented")
        return state.transpose(), options

    def conj(self, state, options: dict[str, Any]):
        return lx.conj(state), options

    def assume_full_rank(self) -> bool:
        return False
