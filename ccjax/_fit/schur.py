"""`SchurCG`: the damped Gauss-Newton steps of the lifted fit, with every point's `(u, v)` eliminated exactly.

The unknowns are `(cage (V, 3), uv (n, 2))` and the residuals `(data (n, 3), *cage-only terms)`, where data
row `i` depends on `uv` only through point `i`'s own `(u_i, v_i)`: the `(u, v)` part of the Jacobian, `J_U`,
is block diagonal (`n` blocks of 3 x 2). Its blocks are read off with two probing products (all `du` at
once, all `dv` at once); the 2x2 systems `A_UU = J_Ui^T J_Ui + uv_damping lambda I` are inverted in closed
form, and conjugate gradients run on the Schur complement in the cage,
`S = J_P^T (I - J_U A_UU^{-1} J_U^T) J_P + lambda I`, one `J` and one `J^T` product per iteration. Then
`duv = A_UU^{-1} (g_U - J_U^T J_P dP)`.
"""

from typing import Any

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import lineax as lx
from jaxtyping import Array, Float, PyTree

from .._errors import InputError
from .linear import AbstractDampedSolver, zeros_of

__all__ = ["SchurCG"]


class SchurCG(AbstractDampedSolver):
    """Damped least-squares steps of the lifted fit, `(u, v)` blocks eliminated exactly (module docs).

    Solves `min |J (dP, duv) - b|^2 + lambda (|dP|^2 + uv_damping |duv|^2)` for an operator `J` from
    `(cage (V, 3), uv (n, 2))` to residuals whose first leaf is the data block `(n, 3)` (depending on `uv`
    row by row) and whose other leaves depend on the cage only. `lambda` is `options["damping"]` (`0`
    when absent: a Gauss-Newton step); a tiny floor keeps the 2x2 blocks invertible.

    **Arguments:**

    - `rtol`: relative residual of the Schur system at which CG stops.
    - `max_steps`: the most CG iterations.
    - `uv_damping`: the damping of the `(u, v)` block relative to the cage's (`0`: tangential motion
      undamped, as point-to-plane steps).
    """

    rtol: float = 1e-3
    max_steps: int = 50
    uv_damping: float = 1.0

    def init(self, operator: lx.AbstractLinearOperator, options: dict[str, Any]):
        del options
        structure = operator.in_structure()
        if not (isinstance(structure, tuple) and len(structure) == 2 and structure[1].shape[-1:] == (2,)):
            raise InputError(
                "SchurCG solves the lifted fit's steps: its unknowns must be (cage (V, 3), uv (n, 2)), got "
                f"{jtu.tree_map(lambda s: s.shape, structure)}; use CGLS for other problems"
            )
        return lx.linearise(operator)

    def compute(self, state, vector: PyTree[Array], options: dict[str, Any]):
        operator = state
        transpose = operator.transpose()
        p_struct, uv_struct = operator.in_structure()
        dtype = p_struct.dtype
        n = uv_struct.shape[0]
        zeros_p = jnp.zeros(p_struct.shape, dtype)
        zeros_uv = jnp.zeros(uv_struct.shape, dtype)
        one, zero = jnp.ones((), dtype), jnp.zeros((), dtype)
        lam = jnp.asarray(options.get("damping", 0.0), dtype)

        # Probes: J e_u and J e_v (every point's u, resp. v, at once): the 3x2 blocks of J_U.
        unit = jnp.stack([jnp.tile(jnp.array([1.0, 0.0], dtype), (n, 1)), jnp.tile(jnp.array([0.0, 1.0], dtype), (n, 1))])
        probes = _data(jax.vmap(lambda e: operator.mv((zeros_p, e)))(unit))
        ju, jv = probes[0], probes[1]  # (n, 3) each
        a = jnp.sum(ju * ju, axis=1)
        b = jnp.sum(ju * jv, axis=1)
        c = jnp.sum(jv * jv, axis=1)
        floor = 1e-7 * jnp.maximum(jnp.mean(a + c), jnp.finfo(dtype).tiny) + 1e-9 * (a + c)
        shift = self.uv_damping * lam + floor
        a, c = a + shift, c + shift
        det = a * c - b * b

        def solve_uu(g: Float[Array, "n 2"]) -> Float[Array, "n 2"]:
            return jnp.stack([c * g[:, 0] - b * g[:, 1], a * g[:, 1] - b * g[:, 0]], axis=1) / det[:, None]

        def j_u(t: Float[Array, "n 2"]) -> Float[Array, "n 3"]:
            return ju * t[:, :1] + jv * t[:, 1:]

        def j_u_t(r: Float[Array, "n 3"]) -> Float[Array, "n 2"]:
            return jnp.stack([jnp.sum(ju * r, axis=1), jnp.sum(jv * r, axis=1)], axis=1)

        def project_out(out):  # data rows: (I - J_U A^{-1} J_U^T) applied
            data = _data(out)
            return _replace(out, data - j_u(solve_uu(j_u_t(data))))

        b_data = _data(vector)
        g_u = j_u_t(b_data)  # J_U^T b
        first_vector = _replace(vector, b_data - j_u(solve_uu(g_u)))

        # CG on S dP = rhs, with one `J^T` and one `J` product site: iteration 0 transposes the right-hand side
        # `J^T (b - J_U A^-1 J_U^T b)`, later iterations `(I - J_U A^-1 J_U^T) J p` (halves compile time).
        def body(carry):
            x, jx, r, p, jp, gamma, gamma0, step, _ = carry
            first = step == 0
            pending = jtu.tree_map(lambda a, b: jnp.where(first, a, b), first_vector, project_out(jp))
            s = transpose.mv(pending)[0] + lam * p  # p = 0 at iteration 0
            pap = jnp.vdot(p, s)
            alpha = jnp.where(first | ~(pap > 0), zero, gamma / jnp.where(pap > 0, pap, one))
            x = x + alpha * p
            jx = jx + alpha * _data(jp)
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

        jp0 = zeros_of(operator.out_structure())
        carry = (zeros_p, jnp.zeros_like(b_data), zeros_p, zeros_p, jp0, one, one, jnp.array(0), jnp.array(False))
        dp, jdp, _, _, _, gamma, gamma0, steps, _ = jax.lax.while_loop(cond, body, carry)
        duv = solve_uu(g_u - j_u_t(jdp))
        finite = jnp.isfinite(gamma) & jnp.isfinite(gamma0) & jnp.all(jnp.isfinite(duv))
        result = lx.RESULTS.where(finite, lx.RESULTS.successful, lx.RESULTS.singular)
        return (dp, duv), result, {"num_steps": jnp.maximum(steps - 1, 0), "max_steps": self.max_steps}

    def transpose(self, state, options: dict[str, Any]):
        raise NotImplementedError("SchurCG solves the lifted fit's steps; it has no transposed solve")

    def conj(self, state, options: dict[str, Any]):
        return state, options

    def assume_full_rank(self) -> bool:
        return False


def _data(out: PyTree[Array]) -> Array:
    """The data block (first leaf) of a residual pytree."""
    return jtu.tree_leaves(out)[0]


def _replace(out: PyTree[Array], data: Array) -> PyTree[Array]:
    """`out` with its data block (first leaf) replaced by `data`."""
    leaves, tree = jtu.tree_flatten(out)
    return jtu.tree_unflatten(tree, [data] + leaves[1:])
