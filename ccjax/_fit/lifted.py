"""`Lifted`: the cage and every target's surface coordinates as the unknowns of one least-squares problem.

Cashman & Fitzgibbon (TPAMI 2013), Taylor et al. (CVPR 2014): minimise
`sum_i w_i |S(P; chart_i, u_i, v_i) - x_i|^2 + regularisation` over the cage `P` and every `(u_i, v_i)` with
Levenberg-Marquardt, in rounds of a few steps. Between rounds, points whose `(u, v)` left `[0, 1]^2` walk into
the neighbouring chart and are projected onto the new surface from there (`ccjax.project`, the cage fixed:
variable projection), targets with a clearly closer sample of the surface are re-seeded there (in the same
projection call), and robust weights and the preconditioner are refreshed. The damping is carried from round
to round (`CarriedTrustRegion`); each damped step is solved by `SchurCG` (the 2x2 `(u, v)` block of every point
eliminated exactly). The surface's derivative in the cage is applied as explicit sparse rows read off with
colour probes (`jacobian.py`), so the compiled solve holds one copy of the evaluator, not its forward and
transposed linearisations as well.

The solve runs in variables scaled by a block-Jacobi preconditioner: one scale per cage vertex (`Round.scales`)
and the exact inverse square root of each point's 2x2 `(u, v)` block `J_uv^T J_uv`, so the damping is
Marquardt's scaled one.
"""

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float, Int

from .jacobian import ChartProbes, probed_surface_points
from .linear import AbstractDampedSolver, as_linear_solver
from .levenberg_marquardt import LevenbergMarquardt, LinearHints
from .method import AbstractFitMethod, FitState
from .problem import FitProblem, finite
from .residuals import FitConstants, Round, cage_residuals
from .schur import SchurCG

__all__ = ["Lifted"]

_RESEED_RATIO = 0.5  # re-seed targets whose nearest surface sample is this much closer
_UV_WEIGHT_FLOOR = 1e-2
"""Least robust weight the `(u, v)` preconditioner assumes. The preconditioned step of a target scales like
`1 / sqrt(weight)`: for a gross outlier down-weighted to 1e-4 its `(u, v)` would leap across charts, the
Levenberg-Marquardt model would fail to predict the reduction, and the shrunken trust region would slow the
whole fit to a crawl (5% outliers: 2-3x the clean fit's error at the convergence test; with the floor, 1.0x)."""
_UV_BLOCK_FLOOR = 1e-3
"""Least 2x2 `(u, v)` block the preconditioner assumes, relative to the median block's trace: no target's `(u, v)`
scale exceeds about 30 times the median. A target projected onto a chart corner at an extraordinary vertex has
tangents there far shorter than the solve's model sees them (it evaluates them inset, `residuals.TANGENT_INSET`):
on the bunny one such target, at `(u, v) = (8e-5, 3e-5)`, got a scale 260 times the median; every step then moved
it across many charts and was rejected, and the trust region collapsed. With this floor instead of `1e-6`
(`fit_scan` at 1,000 faces, with the inset both times): bunny 0.0446% instead of 0.0478% RMS, 37 s instead of 47;
armadillo 0.0641% / 0.0645%, 25 / 29 s; Nefertiti 0.0343% / 0.0352%, 44 / 39 s; Demosthenes 0.0769% / 0.0766%,
34 / 38 s (`benchmarks/RESULTS.md`, section Scans)."""


class Lifted(AbstractFitMethod):
    """Joint Levenberg-Marquardt over the cage and every target's `(u, v)` (module docs).

    **Arguments:**

    - `robust`: `None` (least squares), `"huber"` or `"cauchy"` (iteratively reweighted, on each target's
      distance in excess of its neighbours'; `"cauchy"` for gross outliers, see `AbstractFitMethod.reweight`).
    - `robust_scale`: the robust loss's scale in data units; default `2.5 x 1.4826 x` the median of
      `|distance - neighbours' median distance|` (re-estimated every iteration, at least 0.05% of the
      diagonal).
    - `coverage`: weight of the surface -> scan term relative to the data term: one site per level-1 quad, fixed
      in `(chart, u, v)`, pulled toward the scan, Cauchy-reweighted by its distance so that sites over holes in
      the scan drop out; `0` (the default) fits scan -> surface only. Given the scan's triangles
      (`fit_cage(..., surface=)`), a site is pulled to its closest point on them along that triangle's normal
      (ICP's point-to-plane residual; sites whose closest point is on the scan's boundary, or on a triangle facing
      away, drop out), which leaves the surface free to slide along the scan; an open cage's surface that reaches
      past the scan's edge is pulled back to it (`FitProblem.coverage`). `fit_scan` uses it for scan meshes
      (`MESH_COVERAGE`).
      Without them, a site is pulled along its own normal toward its nearest target point, corrected for the
      surface's curvature (`FitProblem.coverage`); as the site's `(u, v)` is fixed, that leaves a force along
      the surface wherever the target is off to one side, and the cage slides (from Spot's own cage with 1,500
      points on its surface, 0.1 moved a cage vertex by 5.5% of the diagonal and raised the symmetric RMS from
      0.033% to 0.046%). So it is for point clouds, where nothing else holds the surface where the points leave
      it free (`fit_scan` turns it on there too; `benchmarks/RESULTS.md`, section Scans).
    - `solver_steps`: Levenberg-Marquardt steps per round.
    - `newton_steps`: the most Newton steps of each foot-point projection (`ccjax.project`'s `steps`): at the
      start, between rounds and when re-seeded.
    - `reseed`: move targets whose nearest surface sample is clearly closer than their current surface point
      there between rounds.
    - `linear_solver`: the solver of each damped step: `SchurCG` (the default), `CGLS`, or any lineax solver
      (then wrapped so that its `max_steps` counts as an inexact step).
    """

    name: ClassVar[str] = "lifted"
    robust: str | None = None
    robust_scale: float | None = None
    coverage: float = 0.0
    solver_steps: int = 5
    newton_steps: int = 5
    reseed: bool = True
    linear_solver: AbstractDampedSolver = eqx.field(
        default=SchurCG(rtol=1e-2, max_steps=12), converter=as_linear_solver
    )

    def step(self, problem: FitProblem, state: FitState, data: Round) -> tuple[FitState, int]:
        """One round: a Levenberg-Marquardt solve, the chart walk, the projection of every target (re-seeding)."""
        solver = LevenbergMarquardt(self.linear_solver, jnp.asarray(state.step_size))
        uv_scales = problem.device(_uv_scales(state.du, state.dv, np.maximum(state.weights, _UV_WEIGHT_FLOOR)))
        positions, uv, steps, step_size = _lifted_solve(solver, self.solver_steps, problem.constants, problem.probes,
                                                        data, uv_scales)
        positions, uv = finite(positions), finite(uv)
        chart, uv = problem.walk(state.chart, uv)
        if self.reseed:
            chart, uv, du, dv, distances = _reproject(problem, positions, chart, uv, state.distances, self.newton_steps)
        else:
            feet = problem.project(positions, chart, uv, steps=self.newton_steps)
            chart, uv, du, dv = feet.chart, feet.uv, feet.du, feet.dv
            distances = np.linalg.norm(feet.position - problem.targets, axis=1)
        step_size = float(np.clip(float(step_size), 1e-4, 1e4))
        state = state._replace(positions=positions, chart=chart, uv=uv, du=du, dv=dv, distances=distances,
                               step_size=step_size)
        return state, int(steps)


@eqx.filter_jit
def _lifted_solve(
    solver: LevenbergMarquardt,
    max_steps: int,
    constants: FitConstants,
    probes: ChartProbes,
    data: Round,
    uv_scales: Float[Array, "n 2 2"],
) -> tuple[Float[Array, "V 3"], Float[Array, "n 2"], Int[Array, ""], Float[Array, ""]]:
    """`max_steps` Levenberg-Marquardt steps over `(cage, uv)` from `data`; returns the cage, the `uv`, the
    accepted steps and the final trust-region step size."""
    def unscale(z):
        zP, zuv = z
        P = data.positions + data.scales[:, None] * zP
        uv = data.uv + jnp.einsum("nij,nj->ni", uv_scales, zuv)
        return P, uv

    def residuals(z, _):
        P, uv = unscale(z)
        evaluator = constants.evaluator
        points, du, dv = probed_surface_points(evaluator, probes.probes, probes.supports, P, data.chart, uv)
        # The data rows' derivatives in each point's scaled (u, v), in closed form: SchurCG needs no probes.
        w = data.sqrt_weight[:, None]
        blocks = tuple(w * (du * uv_scales[:, 0, j, None] + dv * uv_scales[:, 1, j, None]) for j in range(2))
        out = w * (points - constants.targets), *cage_residuals(constants, data, P)
        return out, LinearHints({"uv_blocks": jax.lax.stop_gradient(blocks)})

    z0 = (jnp.zeros_like(data.positions), jnp.zeros_like(data.uv))
    sol = optx.least_squares(residuals, solver, z0, has_aux=True, max_steps=max_steps, throw=False)
    P, uv = unscale(sol.value)
    return P, uv, sol.stats["num_accepted_steps"], sol.stats["step_size"]


def _uv_scales(
    du: Float[np.ndarray, "n 3"], dv: Float[np.ndarray, "n 3"], weights: Float[np.ndarray, " n"]
) -> Float[np.ndarray, "n 2 2"]:
    """`(n, 2, 2)` inverse square roots of the `(u, v)` blocks `w [du dv]^T [du dv]` (regularised).

    Closed form for 2x2 SPD `H`: `sqrt(H) = (H + s I) / t`, `s = sqrt(det H)`, `t = sqrt(trace H + 2 s)`.
    """
    a = weights * np.sum(du * du, axis=1)
    b = weights * np.sum(du * dv, axis=1)
    c = weights * np.sum(dv * dv, axis=1)
    trace = a + c
    shift = _UV_BLOCK_FLOOR * max(float(np.median(trace)), 1e-30) + 1e-3 * trace
    a, c = a + shift, c + shift
    s = np.sqrt(np.maximum(a * c - b * b, 0.0))
    t = np.sqrt(a + c + 2.0 * s)
    ra, rb, rc = (a + s) / t, b / t, (c + s) / t  # sqrt(H)
    det = ra * rc - rb * rb
    return np.stack([np.stack([rc, -rb], axis=1), np.stack([-rb, ra], axis=1)], axis=1) / det[:, None, None]


def _reproject(problem, positions, chart, uv, previous, steps):
    """Foot points after a round: every target projected from its walked `(chart, uv)`, then re-seeded at its
    nearest surface sample where that sample is clearly closer (`_RESEED_RATIO`) than its foot point and the
    projection from there ends closer.

    The projections from the samples ride in the padding of the reprojection's last chunk
    (`FitProblem.spare_rows`): they are started for the targets whose sample is closer than their distance
    `previous` before the round, a superset of the re-seeded ones unless the round more than doubled a distance;
    those few are projected in a second call.

    **Returns:** `(chart, uv, du, dv, distances)`.
    """
    n = problem.n_points
    sample_distance, sample_chart, sample_uv = problem.nearest_samples(positions)
    ratio = sample_distance / np.maximum(previous, 1e-30)
    started = np.flatnonzero(ratio < 2.0 * _RESEED_RATIO)
    started = started[np.argsort(ratio[started], kind="stable")[: problem.spare_rows(n)]]
    index = np.concatenate([np.arange(n), started])
    feet = problem.project(positions, np.concatenate([chart, sample_chart[started]]),
                           np.concatenate([uv, sample_uv[started]]), steps, index=index)
    chart, uv, du, dv = feet.chart[:n], feet.uv[:n], feet.du[:n], feet.dv[:n]
    distances = np.linalg.norm(feet.position[:n] - problem.targets, axis=1)
    move = np.flatnonzero(sample_distance < _RESEED_RATIO * distances)
    if not move.size:
        return chart, uv, du, dv, distances
    slot = np.full(n, -1)
    slot[started] = n + np.arange(len(started))
    missing = move[slot[move] < 0]
    if missing.size:
        extra = problem.project(positions, sample_chart[missing], sample_uv[missing], steps, index=missing)
        feet = type(feet)(*(np.concatenate([a, b]) for a, b in zip(feet, extra)))
        slot[missing] = len(index) + np.arange(len(missing))
    found = slot[move]
    moved_distance = np.linalg.norm(feet.position[found] - problem.targets[move], axis=1)
    better = moved_distance < distances[move]
    idx, found = move[better], found[better]
    chart, uv, du, dv, distances = chart.copy(), uv.copy(), du.copy(), dv.copy(), distances.copy()
    chart[idx], uv[idx], du[idx], dv[idx] = feet.chart[found], feet.uv[found], feet.du[found], feet.dv[found]
    distances[idx] = moved_distance[better]
    return chart, uv, du, dv, distances
