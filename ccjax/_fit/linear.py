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
        dtype = jtu.tree_leaves(x0)[0].dtype
        one, zero = jnp.ones((), dtype), jnp.zeros((), dtype)
        tiny = jnp.finfo(dtype).tiny

        # One `A^T` and one `A` product site (the loop body starts with `s = A^T r`): halves compile time.
        def body(carry):
            x, r, p, gamma_prev, gamma0, step, _ = carry
            s = transpose.mv(r)
            gamma = _dot(s, s)
            first = step == 0
            gamma0 = jnp.where(first, gamma, gamma0)
            done = (gamma <= (self.rtol**2) * gamma0) | (gamma <= tiny) | ~jnp.isfinite(gamma)
            beta = jnp.where(first, zero, gamma / jnp.where(gamma_prev > 0, gamma_prev, one))
            p = _axpy(beta, p, s)
            q = operator.mv(p)
            qq = _dot(q, q)
            alpha = jnp.where(done | ~(qq > 0), zero, gamma / jnp.where(qq > 0, qq, one))
            x = _axpy(alpha, p, x)
            r = _axpy(-alpha, q, r)
            return x, r, p, gamma, gamma0, step + 1, done

        def cond(carry):
            *_, step, done = carry
            return (step < self.max_steps) & ~done

        carry = (x0, vector, x0, one, one, jnp.array(0), jnp.array(False))
        x, _, _, gamma, gamma0, steps, _ = jax.lax.while_loop(cond, body, carry)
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


def as_linear_solver(value, default) -> lx.AbstractLinearSolver:
    """The inner linear solver: `default` for `None`; other lineax solvers are wrapped in `Truncated`."""
    if value is None:
        return default
    if isinstance(value, (CGLS, Truncated, SchurCG)):
        return value
    if isinstance(value, lx.AbstractLinearSolver):
        return Truncated(value)
    raise TypeError(f"linear_solver must be a lineax.AbstractLinearSolver, got {value!r}")



class SchurCG(lx.AbstractLinearSolver):
    """Damped Gauss-Newton steps of the lifted fit, with every point's `(u, v)` eliminated exactly.

    The unknowns are `(cage (V, 3), uv (n, 2))` and the residuals `(data (n, 3), *cage-only terms)`, where
    data row `i` depends on `uv` only through point `i`'s own `(u_i, v_i)`: the `(u, v)` part of the Jacobian,
    `J_U`, is block diagonal (`n` blocks of 3 x 2). Its blocks are read off with two probing products (all
    `du` at once, all `dv` at once); the 2x2 systems `J_Ui^T J_Ui + lambda_U I` are inverted in closed form,
    and conjugate gradients run on the Schur complement in the cage,
    `S = J_P^T (I - J_U A_UU^{-1} J_U^T) J_P + lambda I`, one `J` and one `J^T` product per iteration. Then
    `duv = A_UU^{-1} (g_U - J_U^T J_P dP)`.

    Works for the operator optimistix's Levenberg-Marquardt hands its linear solver (`[J; sqrt(lambda) I]`,
    whose damping it reads off the probes) and for plain Gauss-Newton (`J`). `uv_damping` scales the damping
    of the `(u, v)` block relative to the cage's (`0`: tangential motion undamped, as point-to-plane steps;
    a tiny floor keeps the 2x2 blocks invertible).

    **Arguments:** `rtol` (relative residual of the Schur system), `max_steps` (CG iterations),
    `uv_damping`.
    """

    rtol: float = 1e-3
    max_steps: int = 50
    uv_damping: float = 1.0

    def init(self, operator, options):
        del options
        return lx.linearise(operator)

    def compute(self, state, vector, options):
        del options
        operator = state
        transpose = operator.transpose()
        structure = operator.in_structure()
        p_struct, uv_struct = structure
        damped = _is_damped(operator.out_structure(), structure)
        dtype = p_struct.dtype
        n = uv_struct.shape[0]
        zeros_p = jnp.zeros(p_struct.shape, dtype)
        zeros_uv = jnp.zeros(uv_struct.shape, dtype)
        one, zero = jnp.ones((), dtype), jnp.zeros((), dtype)

        # Probes: J e_u and J e_v (every point's u, resp. v, at once): the 3x2 blocks of J_U.
        unit = jnp.stack([jnp.tile(jnp.array([1.0, 0.0], dtype), (n, 1)), jnp.tile(jnp.array([0.0, 1.0], dtype), (n, 1))])
        probes = jax.vmap(lambda e: operator.mv((zeros_p, e)))(unit)
        ju, jv = _data(probes, damped)[0], _data(probes, damped)[1]  # (n, 3) each
        lam = jnp.mean(_damped_uv(probes, damped)[0][:, 0]) ** 2 if damped else zero
        a = jnp.sum(ju * ju, axis=1)
        b = jnp.sum(ju * jv, axis=1)
        c = jnp.sum(jv * jv, axis=1)
        floor = 1e-7 * jnp.maximum(jnp.mean(a + c), jnp.finfo(dtype).tiny) + 1e-9 * (a + c)
        shift = self.uv_damping * lam + floor
        a, c = a + shift, c + shift
        det = a * c - b * b

        def solve_uu(g):  # (n, 2) -> A_UU^{-1} g
            return jnp.stack([c * g[:, 0] - b * g[:, 1], a * g[:, 1] - b * g[:, 0]], axis=1) / det[:, None]

        def j_u(t):  # (n, 2) -> (n, 3)
            return ju * t[:, :1] + jv * t[:, 1:]

        def j_u_t(r):  # (n, 3) -> (n, 2)
            return jnp.stack([jnp.sum(ju * r, axis=1), jnp.sum(jv * r, axis=1)], axis=1)

        def project_out(out):  # data rows: (I - J_U A^{-1} J_U^T) applied; damped uv rows zeroed
            data = _data(out, damped)
            data = data - j_u(solve_uu(j_u_t(data)))
            return _replace(out, damped, data)

        b_data = _data(vector, damped)
        g_u = j_u_t(b_data)  # J_U^T b (damped rows of b are zero in an LM step)
        correction = _replace(jtu.tree_map(jnp.zeros_like, vector), damped, j_u(solve_uu(g_u)))
        first_vector = jtu.tree_map(lambda x, y: x - y, vector, correction)

        # CG on S dP = rhs, with one `J^T` and one `J` product site: iteration 0 transposes the right-hand side
        # `J^T (b - J_U A^-1 J_U^T b)`, later iterations `(I - J_U A^-1 J_U^T) J p` (halves compile time).
        def body(carry):
            x, jx, r, p, jp, gamma, gamma0, step, _ = carry
            first = step == 0
            pending = jtu.tree_map(lambda a, b: jnp.where(first, a, b), first_vector, project_out(jp))
            s = transpose.mv(pending)[0]
            pap = jnp.vdot(p, s)
            alpha = jnp.where(first | ~(pap > 0), zero, gamma / jnp.where(pap > 0, pap, one))
            x = x + alpha * p
            jx = jx + alpha * _data(jp, damped)
            r = jnp.where(first, s, r - alpha * s)
            gamma_new = jnp.vdot(r, r)
            gamma0 = jnp.where(first, gamma_new, gamma0)
            done = (gamma_new <= (self.rtol**2) * gamma0) | ~(gamma_new > 0) | ~jnp.isfinite(gamma_new)
            beta = jnp.where(first, zero, gamma_new / jnp.where(gamma > 0, gamma, one))
            p = r + beta * p
            jp = operator.mv((p, zeros_uv))
            return x, jx, r, p, jp, gamma_new, gamma0, step + 1, done

        def cond(carry):
            *_, step, done = carry
            return (step <= self.max_steps) & ~done

        jp0 = operator.out_structure()
        jp0 = jtu.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), jp0)
        carry = (zeros_p, jnp.zeros_like(b_data), zeros_p, zeros_p, jp0, one, one, jnp.array(0), jnp.array(False))
        dp, jdp, _, _, _, gamma, gamma0, steps, _ = jax.lax.while_loop(cond, body, carry)
        duv = solve_uu(g_u - j_u_t(jdp))
        finite = jnp.isfinite(gamma) & jnp.isfinite(gamma0) & jnp.all(jnp.isfinite(duv))
        result = lx.RESULTS.where(finite, lx.RESULTS.successful, lx.RESULTS.singular)
        return (dp, duv), result, {"num_steps": jnp.maximum(steps - 1, 0), "max_steps": self.max_steps}

    def transpose(self, state, options):
        raise NotImplementedError("SchurCG solves the lifted fit's steps; it has no transposed solve")

    def conj(self, state, options):
        return state, options

    def assume_full_rank(self) -> bool:
        return False


def _is_damped(out_structure, in_structure) -> bool:
    """Whether the operator is optimistix LM's `[J; sqrt(lambda) I]`: outputs `(residuals, copy of inputs)`."""
    if isinstance(out_structure, tuple) and len(out_structure) == 2:
        second = out_structure[1]
        return jtu.tree_structure(second) == jtu.tree_structure(in_structure) and all(
            a.shape == b.shape for a, b in zip(jtu.tree_leaves(second), jtu.tree_leaves(in_structure))
        )
    return False


def _data(out, damped: bool):
    """The data block (first leaf of the residuals) of an operator output."""
    residuals = out[0] if damped else out
    return jtu.tree_leaves(residuals)[0]


def _damped_uv(out, damped: bool):
    return out[1][1]


def _replace(out, damped: bool, data):
    """`out` with its data block replaced by `data` and (if damped) its `(u, v)` damping rows zeroed."""
    if damped:
        residuals, (dp, duv) = out
        leaves, tree = jtu.tree_flatten(residuals)
        return jtu.tree_unflatten(tree, [data] + leaves[1:]), (dp, jnp.zeros_like(duv))
    leaves, tree = jtu.tree_flatten(out)
    return jtu.tree_unflatten(tree, [data] + leaves[1:])
