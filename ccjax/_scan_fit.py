"""`ccjax.fit_scan`: the whole job from a raw scan (a file, a trimesh, points) to a fitted control cage.

It imports without JAX (the fit imports it when it runs). This layer sits above `io` (it reads scans and bundled scans) and `_fit` (it fits); the work is done by
`ccjax/_fit/fit_scan.py`.
"""

import time
from collections.abc import Callable

import numpy as np
from jaxtyping import Float

from ._fit.fit_scan import fit_scan_data
from ._fit.regularizers import Regularization
from ._topology.mesh import Mesh
from .io._scan_cage import scan_points_and_surface

__all__ = ["fit_scan"]


def fit_scan(
    scan,
    n_faces: int = 1000,
    *,
    cage: tuple[Mesh, Float[np.ndarray, "n_vertices 3"]] | None = None,
    refinements: int | None = None,
    target_rms: float | None = None,
    close_holes: bool = True,
    max_hole: float = 0.25,
    max_points: int | None = 100_000,
    method="lifted",
    regularization: Regularization | float | dict | None = None,
    max_steps: int = 40,
    tol: float = 1e-4,
    metrics: bool = True,
    progress: bool | Callable[[str], None] = True,
    seed: int = 0,
) -> "FitResult":
    """Fits a Catmull-Clark control cage to a scan: builds the cage (`ccjax.cage_from_scan`), fits it
    (`ccjax.fit_cage`), optionally coarse to fine, and measures the result.

    **Arguments:**

    - `scan`: a path (any format of `ccjax.load_scan`: a mesh, or a point cloud), the name of a bundled scan
      (`ccjax.BUNDLED_SCANS`, e.g. `"nefertiti"`), a `trimesh.Trimesh`, an `(n, 3)` array of points, or a
      `(points, trimesh or None)` pair as returned by `ccjax.load_scan`.
    - `n_faces`: the budget of cage faces of the final cage (a closed quad cage has about as many vertices).
    - `cage`: `(mesh, positions)` to start from instead of building one (then `n_faces` and `refinements`
      only apply through `refinements`).
    - `refinements`: coarse-to-fine steps: build a cage of `n_faces / 4^refinements` faces, fit it, then
      `refinements` times refine it once (Catmull-Clark: 4x the faces, the same limit surface) and refit.
      Default `0` (fit the final cage directly: as accurate and faster on the benchmark scans,
      `benchmarks/RESULTS.md`).
    - `target_rms`: stop refining once the RMS scan -> surface distance is at most this fraction of the
      scan's bounding-box diagonal.
    - `close_holes`, `max_hole`: as `ccjax.cage_from_scan` (`close_holes=False`: the cage's boundaries follow
      the scan's).
    - `max_points`: fit at most this many points (area samples of a larger scan mesh; `None`: all points). A
      scan mesh with fewer than 5 points per cage face is fitted to its points and area samples of its triangles
      (10 per face in all): with fewer, the surface wiggles between the points.
    - `method`, `regularization`, `max_steps`, `tol`: as `ccjax.fit_cage` (`method`: `"lifted"`,
      `"closest_point"` or a `ccjax.Lifted(...)` / `ccjax.ClosestPoint(...)`), for every stage (stages after the
      first use the final smoothness weight throughout).
    - `metrics`: measure the result (`result.surface_distance`: scan -> surface, surface -> scan, and the
      surface over the scan's holes apart); a few seconds.
    - `progress`: a line per stage (surface, cage, each fit, metrics) and the fit's progress bar on stderr
      when it is a terminal; or a callable that receives each stage's line.
    - `seed`: seeds the samples (of the metrics, and of `max_points`).

    **Returns:** a `FitResult`: `.mesh` and `.positions` are the fitted cage (save them with `ccjax.save_obj`),
    `.initial_mesh` / `.initial_positions` the cage built, `.stages` a `FitStage` per fit, `.compile_time`,
    `.surface_distance` and `.timings` (seconds: `"load"`, `"cage"`, `"fit"`, `"metrics"`, `"total"`).

    **Behaviour on bad input:** as `ccjax.cage_from_scan` (`InputError` for no points, NaN or Inf coordinates,
    a point cloud too small or collinear, `n_faces` too small for the scan's genus; components under 2% of the
    area dropped with a `UserWarning`, the others fitted together as a cage of as many components;
    non-manifold faces dropped and the gaps closed like holes), and `InputError` for fewer than 4 points,
    points that coincide, or `n_faces / 4^refinements` below 8, all before anything is fitted.

    !!! Example
        ```python
        result = ccjax.fit_scan("nefertiti", n_faces=1000)
        print(result.surface_distance)
        ccjax.save_obj("nefertiti_cage.obj", result.mesh, result.positions)
        ```
    """
    start = time.perf_counter()
    points, surface = scan_points_and_surface(scan)
    load = time.perf_counter() - start
    result = fit_scan_data(
        points, surface, n_faces, cage=cage, refinements=refinements, target_rms=target_rms,
        close_holes=close_holes, max_hole=max_hole, max_points=max_points, method=method,
        regularization=regularization, max_steps=max_steps, tol=tol, metrics=metrics, progress=progress, seed=seed,
    )
    result.timings["load"] = load
    result.timings["total"] = time.perf_counter() - start
    return result
