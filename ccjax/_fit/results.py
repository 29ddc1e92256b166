"""What a fit returns: `FitResult`, its per-iteration `FitHistory`, termination reasons and `FitError`."""

import dataclasses

import numpy as np
import optimistix as optx
from jaxtyping import Float, Int

from .._topology.mesh import Mesh
from .metrics import SurfaceDistance

__all__ = ["RESULTS", "Correspondences", "FitError", "FitHistory", "FitResult", "FitStage"]


class RESULTS(optx.RESULTS):  # pyright: ignore
    """Why a fit stopped. Extends `optimistix.RESULTS` (so solver failures keep their own messages).

    `RESULTS[result]` is the message of a member (empty for `successful`).
    """

    converged = "The fit converged: the RMS distance (or the cage) stopped changing, relative to `tol`."
    max_iterations = "The fit stopped at `max_steps` iterations before meeting the convergence test."
    fit_diverged = (
        "The fit diverged: the loss grew by orders of magnitude; try a stronger `regularization`, a better "
        "initial cage, or `method=ccjax.ClosestPoint()`."
    )
    fit_nonfinite = (
        "NaN or Inf appeared during the fit; the last finite cage is returned. Check the target for extreme "
        "coordinates and try a stronger `regularization`."
    )
    stalled = "The fit stopped making progress (no accepted solver step in an iteration)."


class FitError(RuntimeError):
    """A fit that failed (diverged or produced NaN); `.result` is the `FitResult` with the last good cage."""

    def __init__(self, message: str, result: "FitResult | None" = None):
        super().__init__(message)
        self.result = result


@dataclasses.dataclass(frozen=True)
class Correspondences:
    """The surface point assigned to each target point: Ptex chart `chart (n,)` and `u, v (n,)` in `[0, 1]`.

    `chart` indexes `mesh.ptex_faces()` (the chart index of `ccjax.LimitEvaluator`). Unpacks as
    `chart, u, v = correspondences`.
    """

    chart: Int[np.ndarray, " n"]
    u: Float[np.ndarray, " n"]
    v: Float[np.ndarray, " n"]

    @property
    def uv(self) -> Float[np.ndarray, "n 2"]:
        return np.stack([self.u, self.v], axis=1)

    def __len__(self) -> int:
        return len(self.chart)

    def __iter__(self):
        return iter((self.chart, self.u, self.v))


@dataclasses.dataclass
class FitHistory:
    """Per-iteration record (index 0 is the initial state).

    **Attributes** (all `(n_iterations + 1,)` numpy arrays): `loss` (the objective minimised: robust data term
    plus regularisation, both as `0.5 * sum of squared residuals`), `rms` and `max` (root-mean-square and
    largest distance from the target points to their surface points, in the units of the data), `step_time`
    (seconds spent in that iteration), `time` (seconds since the start, including setup), `solver_steps`
    (accepted optimistix steps in that iteration), `moved` (largest cage vertex displacement in that
    iteration, in the units of the data).
    """

    loss: list = dataclasses.field(default_factory=list)
    rms: list = dataclasses.field(default_factory=list)
    max: list = dataclasses.field(default_factory=list)
    step_time: list = dataclasses.field(default_factory=list)
    time: list = dataclasses.field(default_factory=list)
    solver_steps: list = dataclasses.field(default_factory=list)
    moved: list = dataclasses.field(default_factory=list)

    def append(self, *, loss, rms, max, step_time, time, solver_steps, moved=0.0) -> None:
        self.loss.append(float(loss))
        self.rms.append(float(rms))
        self.max.append(float(max))
        self.step_time.append(float(step_time))
        self.time.append(float(time))
        self.solver_steps.append(int(solver_steps))
        self.moved.append(float(moved))

    def finish(self) -> "FitHistory":
        """Freezes the lists into numpy arrays."""
        for field in dataclasses.fields(self):
            setattr(self, field.name, np.asarray(getattr(self, field.name)))
        return self

    def __len__(self) -> int:
        return len(self.loss)


@dataclasses.dataclass(frozen=True)
class FitStage:
    """One cage of a coarse-to-fine fit: its size, the fit's outcome on it and its cost.

    **Attributes:** `n_vertices`, `n_faces`, `rms`, `max` (target -> surface, data units), `n_iterations`,
    `seconds` (wall time of the stage), `compile_time` (of which compiling), `result` (a `RESULTS` member).
    """

    n_vertices: int
    n_faces: int
    rms: float
    max: float
    n_iterations: int
    seconds: float
    compile_time: float
    result: RESULTS


@dataclasses.dataclass
class FitResult:
    """The outcome of `ccjax.fit_cage`.

    **Attributes:**

    - `positions`: `(n_vertices, 3)` float64, the fitted cage.
    - `correspondences`: a `Correspondences` `(chart, u, v)` per target point on the fitted limit surface.
    - `history`: a `FitHistory`.
    - `result`: a `RESULTS` member (`RESULTS.converged`, `RESULTS.max_iterations`, or a failure).
    - `message`: the human-readable termination reason.
    - `method`: `"lifted"` or `"closest_point"`.
    - `n_iterations`: outer iterations run (LM rounds for `lifted`, alternations for `closest_point`).
    - `diagonal`: the bounding-box diagonal of the target (all relative figures use it).
    - `weights`: `(n,)` final robust weights of the target points (1 without a robust loss).
    - `distances`: `(n,)` distance from each target point to its surface point.
    - `mesh`: the cage's `Mesh` (for `fit_scan`, the cage it built and refined).
    - `initial_positions`: `(n_vertices_0, 3)` the starting cage (of `initial_mesh`).
    - `initial_mesh`: the starting cage's `Mesh` (`mesh` unless coarse-to-fine fitting refined it).
    - `compile_time`: seconds spent tracing and compiling during the fit (included in `history.time`; near
      0 when the solves were compiled before, in this process or in JAX's persistent cache).
    - `stages`: the `FitStage` of each cage of a coarse-to-fine fit (one for `fit_cage`).
    - `surface_distance`: for `fit_scan`, the `SurfaceDistance` of the fitted limit surface to the scan
      (surface over the scan's holes reported apart); `None` for `fit_cage`.
    - `timings`: for `fit_scan`, seconds per stage (`"load"`, `"cage"`, `"fit"`, `"metrics"`, `"total"`).
    - `hole_fill`: for `fit_scan`, a `trimesh.Trimesh` of the patches that closed the scan's holes (`None` when
      none were closed): `ccjax.plot_fit` leaves the surface over them out of its RMS, as the metrics do.
    """

    positions: Float[np.ndarray, "n_vertices 3"]
    correspondences: Correspondences
    history: FitHistory
    result: RESULTS
    message: str
    method: str
    n_iterations: int
    diagonal: float
    weights: Float[np.ndarray, " n"]
    distances: Float[np.ndarray, " n"]
    mesh: Mesh | None = None
    initial_positions: Float[np.ndarray, "n_initial 3"] | None = None
    initial_mesh: Mesh | None = None
    compile_time: float = 0.0
    stages: tuple["FitStage", ...] = ()
    surface_distance: SurfaceDistance | None = None
    timings: dict = dataclasses.field(default_factory=dict)
    hole_fill: "trimesh.Trimesh | None" = None

    @property
    def successful(self) -> bool:
        """Whether the fit ended normally (converged or ran its `max_steps`)."""
        return self.result in (RESULTS.converged, RESULTS.max_iterations, RESULTS.successful)

    @property
    def rms(self) -> float:
        """Final RMS target-to-surface distance."""
        return float(np.sqrt(np.mean(self.distances**2)))

    @property
    def max_distance(self) -> float:
        return float(self.distances.max())

    def summary(self) -> str:
        h = self.history
        stages = f" over {len(self.stages)} cages" if len(self.stages) > 1 else ""
        compiled = f" ({self.compile_time:.1f} s compiling)" if self.compile_time >= 0.05 else ""
        return (
            f"{self.method}: {self.n_iterations} iterations{stages}, {self._seconds():.2f} s{compiled}, RMS "
            f"{self.rms:.4g} ({100 * self.rms / self.diagonal:.3f}% of diagonal), max {self.max_distance:.4g} "
            f"({100 * self.max_distance / self.diagonal:.3f}%): {self.message}"
        )

    def _seconds(self) -> float:
        if len(self.stages) > 1:
            return float(sum(stage.seconds for stage in self.stages))
        return float(self.history.time[-1])

    def __repr__(self) -> str:
        return f"FitResult({self.summary()})"
