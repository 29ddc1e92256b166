"""`ccjax.fit_scan`: the whole job from a raw scan (a file, a bundled name, a trimesh, points) to a fitted control
cage, coarse to fine, with its accuracy. This layer sits above `io` (it reads scans) and `_fit` (it fits); it
imports without JAX (the fit is imported when it runs).

The stages, each reported by a progress line:

1. **Surface** (`scan_surface`): the scan cleaned (or reconstructed from bare points) and its small holes
   closed; the patches closing them are kept to tell the surface over holes apart in the metrics.
2. **Cage** (`cage_choices`): a cage of `n_faces / 4^refinements` faces whose limit surface lies on the scan
   (Instant Meshes quads, or the mixed cage of quads and triangles on detailed scans; creased along sharp
   features), or the cage given; when the closest placed cage is the adaptive one, the next best is fitted as
   well for `RACE_STEPS` iterations, and only the closer of the two then (`surface_distance`) is fitted on.
3. **Fit** (`fit_cage`), then `refinements` times: one Catmull-Clark step of the fitted cage (4x the faces,
   the same limit surface) and a refit from there, with the final smoothness weight only (the continuation
   of the first fit is not needed from a cage already on the scan). Refinement stops early once the RMS
   target -> surface distance is at most `target_rms` of the diagonal. The targets are the points of the
   cleaned scan (parts the cleaning dropped are not fitted; the metrics still measure them).
4. **Polish** (`fit_limit_to_surface(closest=True)`, `polish` steps): the symmetric limit placement of step 2
   from the fitted cage, with each area sample of the scan matched to its closest point on the limit surface,
   pulling back the surface where the fit, which pulls it toward the scan's points only, let it drift where
   there are none; then `refits` times a short refit from there (final smoothness weight) and a polish.
   The polished result is kept only if it is no farther from the scan than the fit before it (symmetric RMS at
   most `POLISH_RMS_SLACK` = 5% higher, symmetric max at most `POLISH_MAX_SLACK` times higher; for a point cloud
   the scan -> surface RMS and max, the only direction it measures exactly): on an open range scan with a ragged
   edge (`bun000`) the polish raised the scan -> surface max from 1.1% to 5.2% of the diagonal, and on
   Nefertiti's bare vertices it pulled the surface toward their Poisson reconstruction, 0.14% RMS from the scan.
5. **Metrics** (`surface_distance`): scan -> surface, surface -> scan, and the surface over holes apart.
"""

import dataclasses
import sys
import time
from collections.abc import Callable

import numpy as np
from jaxtyping import Float

from ._errors import InputError
from ._fit.cage_from_scan import (
    MIN_FACES,
    cage_choices,
    cage_topology,
    check_cage_options,
    fit_limit_to_surface,
    scan_surface,
)
from ._fit.metrics import SurfaceDistance, surface_distance
from ._fit.regularizers import Regularization, resolve_regularization
from ._inputs import check_integer, check_number, check_points
from ._refinement.hierarchy import subdivide
from ._topology.mesh import Mesh
from .io._scan_cage import scan_points_and_surface

__all__ = ["DEFAULT_MAX_POINTS", "DEFAULT_POLISH", "DEFAULT_REFINEMENTS", "DEFAULT_REFITS",
           "MIN_POINTS_PER_FACE", "POLISH_MAX_SLACK", "POLISH_RMS_SLACK", "RACE_STEPS", "REFIT_STEPS",
           "CLOUD_COVERAGE", "MESH_COVERAGE", "fit_scan", "polish_kept"]

MIN_POINTS_PER_FACE = 5
"""A scan mesh with fewer points than this per cage face is fitted to its points and area samples of its mesh."""

DEFAULT_REFINEMENTS = 0
"""Coarse-to-fine refinements of `fit_scan` by default: fitting the final-size cage directly was as accurate
and faster on the four benchmark scans (`benchmarks/RESULTS.md`, section Scans)."""

DEFAULT_POLISH = 4
"""Symmetric limit-placement steps after the fit (`polish`): the fit pulls the surface to the scan's points only
(scan -> surface), so where no point lies (tips of thin parts, folds) the surface can drift; Gauss-Newton steps
of `fit_limit_to_surface` (both directions) halved the max error on the four benchmark scans and lowered the
symmetric RMS on all four. Since its scan -> surface term uses the closest points of the limit surface (not its
nearest vertices), 4 steps gain over 2 on six scans of seven (Nefertiti from the same fit: 0.0366% / 0.569% ->
0.0361% / 0.430%; `benchmarks/RESULTS.md`, section Scans)."""

DEFAULT_REFITS = 1
"""Refits after the first polish (`refits`): the fit again from the polished cage, with the final smoothness weight
and at most `REFIT_STEPS` iterations, then a polish again."""

MESH_COVERAGE = 0.05
"""The weight of the surface -> scan term (`ccjax.Lifted(coverage=...)`) in `fit_scan`'s fits of a scan mesh when
`method` is given by name. The fit proper pulls the surface toward the scan's points only (scan -> surface), so
where they leave it free (tips of thin parts, folds, gaps) it drifts; the term pulls one site per level-1 quad onto
the scan: to its closest point on the scan's triangles (those the fit keeps: not the small components and faces on
non-manifold edges that the cage leaves out), along that triangle's normal (`ccjax.fit_cage(..., surface=)`; sites
whose closest point is on the scan's boundary, or on a triangle facing away, drop out). On the 12 benchmark rows
(`benchmarks/RESULTS.md`, section Scans, 25 Dec 07:00) the max is then no worse than QEM's in all 12 (before: 11;
Nefertiti at 500 faces 0.886% -> 0.605%) and the symmetric RMS ratio to QEM's is higher in 9 rows (Demosthenes
1.48x -> 1.54x at 1,000 faces, 1.29x -> 1.37x at 2,000), lower by at most 1% in three. With 0.1 the RMS is up to 7%
lower still, but the fits take up to 1.5x the iterations (the bunny at 1,000 faces 31 against 21; at 0.05 21, as
without the term). An open cage's surface that reaches past the scan's edge is pulled back to it (with the
boundary's corners, `boundary_corners`): Demosthenes with `close_holes=False` at 1,000 faces 0.0990% / 1.225% ->
0.0886% / 1.007%, a synthetic open height field 0.0243% / 0.871% -> 0.0170% / 0.494% (section Scans, 25 Dec
08:55)."""

CLOUD_COVERAGE = 0.1
"""The weight of the surface -> scan term in `fit_scan`'s fits of a bare point cloud when `method` is given by
name. There are no triangles: each site is pulled toward its nearest point, corrected for the surface's curvature,
and the polish places on the points alone, so nothing else holds the surface where the points leave it free. From
the vertices alone of the four benchmark scans at 1,000 faces, measured against their meshes, symmetric RMS / max
without and with it: bunny 0.0661% / 1.91% -> 0.0447% / 0.53%, armadillo 0.0686% / 1.00% -> 0.0682% / 0.96%,
Nefertiti 0.0358% / 0.46% -> 0.0348% / 0.38%, Demosthenes 0.104% / 2.59% -> 0.0867% / 1.86%."""

POLISH_MAX_SLACK = 1.25
"""The polished result may have a symmetric max distance up to this factor above the fit before the polish (and
a symmetric RMS at most `POLISH_RMS_SLACK` times higher); otherwise the fit before the polish is kept."""

POLISH_RMS_SLACK = 1.05
"""See `POLISH_MAX_SLACK`: the polish often trades a few percent of RMS for a lower max (Nefertiti at 1,000 faces:
RMS 0.0408% -> 0.0411%, max 0.476% -> 0.443%; at 2,000 faces with `tol=1e-5`: 0.0247% -> 0.0259%, max 0.843% ->
0.339%, a fold the fit had left); a larger RMS loss is not taken."""

REFIT_STEPS = 6
"""The most iterations of each refit (`refits`). With the surface -> scan term the refit of the armadillo at 2,000
faces ran to the 10 it had: at 6 the benchmark's 12 rows (`benchmarks/RESULTS.md`, section Scans, 25 Dec 10:15)
keep their RMS within 0.6% and their max no worse than QEM's (Demosthenes at 1,000 faces 0.879% -> 0.976%, QEM
1.048%), and the armadillo at 2,000 takes 59.3 s instead of 61.8."""

RACE_STEPS = 8
"""When `cage_choices` gives two cages (the adaptive cage placed closest, and the next best), both are fitted this
many iterations (by then the default smoothness continuation is at its final weight), and only the closer of the two
(`surface_distance`: symmetric RMS; scan -> surface for a point cloud, as `polish_kept` judges) is fitted on,
polished and refitted. Fitting both to the end and keeping the closer after
the polish cost 89 s of fitting on the synthetic hand at 50,000 points (`benchmarks/RESULTS.md`, section
Scans)."""

DEFAULT_MAX_POINTS = 50_000
"""Points fitted by default (`max_points`): a larger scan is fitted to this many area samples of its mesh (or a
random subset of its points). Against 100,000 on four scans of 97k-181k points (`benchmarks/RESULTS.md`, section
Scans): symmetric RMS 0.0089% against 0.0100% (fingers), 0.0076% / 0.0077% (a machined part), 0.0036% / 0.0036%
(genus 3), 0.0423% / 0.0428% (the bunny subdivided once), in 48-77% of the time."""


def fit_scan(
    scan,
    n_faces: int = 1000,
    *,
    cage: tuple[Mesh, Float[np.ndarray, "n_vertices 3"]] | None = None,
    refinements: int | None = None,
    target_rms: float | None = None,
    close_holes: bool = True,
    max_hole: float = 0.25,
    max_points: int | None = DEFAULT_MAX_POINTS,
    method="lifted",
    regularization: Regularization | float | dict | None = None,
    max_steps: int = 60,
    tol: float = 1e-5,
    polish: int | None = None,
    refits: int | None = None,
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
    - `n_faces`: the budget of cage faces of the final cage (a closed quad cage has about as many vertices, the
      mixed cage about 0.83 times as many).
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
    - `max_points`: fit at most this many points (default 50,000: area samples of a larger scan mesh, or a random
      subset of a larger point cloud; `None`: all points). A
      scan mesh with fewer than 5 points per cage face is fitted to its points and area samples of its triangles
      (10 per face in all): with fewer, the surface wiggles between the points.
    - `method`, `regularization`, `max_steps`, `tol`: as `ccjax.fit_cage` (`method`: `"lifted"`,
      `"closest_point"` or a `ccjax.Lifted(...)` / `ccjax.ClosestPoint(...)`; a method named by a string gets
      the surface -> scan term: onto the scan's triangles for a mesh, `coverage=MESH_COVERAGE`, toward the points
      for a point cloud, `CLOUD_COVERAGE`), for every stage
      (stages after the first use the final smoothness weight throughout). `tol` defaults to 1e-5 here, a tenth
      of `fit_cage`'s, and `max_steps` to 60 (`fit_cage`: 40): at 1e-4 the fits stopped while each iteration still
      gained up to 1% of the RMS (Nefertiti at 500 faces: 0.0954% -> 0.0703%, 19 s -> 39 s;
      `benchmarks/RESULTS.md`, section Scans).
    - `polish`: Gauss-Newton steps of the symmetric limit placement (`ccjax.cage_from_scan`'s step 4: closest
      scan points of the limit surface's vertices and the surface's closest points to area samples of the scan,
      host sparse least squares) after the fit; default 4, `0` for none. The fit pulls the surface toward the
      scan's points only, so where the scan has no points (tips of thin parts, folds) the surface can drift
      away from it; the polish pulls it back (max error halved on the benchmark scans). For a point cloud it
      places on the points (tangent planes from their reconstruction) and is kept or not by the scan -> surface
      distances; with `cage` given a point cloud has no reconstruction, and the polish is skipped. After it,
      `result.positions` is the polished cage, while `result.distances` and `.correspondences` are the last
      fit's (before its polish).
    - `refits`: after the polish, fit again from the polished cage (final smoothness weight, at most 10 iterations)
      and polish again, this many times; default 1 (`result.history` holds the fit's records, then the refit's,
      whose first is the polished cage).
    - `metrics`: measure the result (`result.surface_distance`: scan -> surface, surface -> scan, and the
      surface over the scan's holes apart); a few seconds.
    - `progress`: a line per stage (surface, cage, each fit, metrics) and the fit's progress bar on stderr
      when it is a terminal; or a callable that receives each stage's line.
    - `seed`: seeds the samples (of the metrics, and of `max_points`).

    **Returns:** a `FitResult`: `.mesh` and `.positions` are the fitted cage (save them with `ccjax.save_obj`),
    `.initial_mesh` / `.initial_positions` the cage built, `.stages` a `FitStage` per fit, `.compile_time` (of
    every fit, a raced cage's that lost included), `.surface_distance`, `.timings` (seconds: `"load"`, `"cage"`,
    `"fit"`, `"metrics"`, `"total"`) and `.hole_fill` (the patches that closed the scan's holes, or `None`:
    `ccjax.plot_fit` reads it).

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
    timings = {"load": time.perf_counter() - start}
    say = _reporter(progress)
    points = check_points(points, name="scan")
    if len(points) < 4:
        raise InputError(f"a scan needs at least 4 points to fit a surface to, got {len(points)}")
    if not np.ptp(points, axis=0).any():
        raise InputError(f"the scan's {len(points)} points coincide: there is no surface to fit")
    check_cage_options(n_faces, "quads", max_hole)
    refinements = DEFAULT_REFINEMENTS if refinements is None else check_integer(refinements, "refinements", 0)
    if target_rms is not None:
        target_rms = check_number(target_rms, "target_rms", minimum=0.0)
    if max_points is not None:
        check_integer(max_points, "max_points", 4)
    polish = DEFAULT_POLISH if polish is None else check_integer(polish, "polish", 0)
    refits = DEFAULT_REFITS if refits is None else check_integer(refits, "refits", 0)
    regularization = Regularization() if regularization is None else resolve_regularization(regularization)

    t0 = time.perf_counter()
    if cage is None:
        coarse_faces = int(round(n_faces / 4**refinements))
        if coarse_faces < MIN_FACES:
            raise InputError(f"n_faces={n_faces} with refinements={refinements} leaves a coarse cage of "
                             f"{coarse_faces} faces, fewer than {MIN_FACES}: use fewer refinements")
        filled, hole_fill = scan_surface(points, surface, close_holes=close_holes, max_hole=max_hole)
        topology = cage_topology(Mesh(np.asarray(filled.faces), len(filled.vertices)))
        say(f"surface: {len(filled.faces):,} triangles, {topology['components']} component(s), genus "
            f"{topology['genus']}, {topology['boundary_loops']} boundary loop(s)"
            + (f", {len(hole_fill.faces):,} triangles closing holes" if hole_fill is not None else "")
            + f" ({time.perf_counter() - t0:.1f} s)")
        choices = cage_choices(filled, coarse_faces)
    else:
        choices = [cage]
        hole_fill = filled = None
        if _has_mesh(surface):
            filled, hole_fill = scan_surface(points, surface, close_holes=close_holes, max_hole=max_hole)
    timings["cage"] = time.perf_counter() - t0
    mesh, positions = choices[0]
    also = (f"; racing it against the next best cage ({choices[1][0].n_faces:,} faces)" if len(choices) > 1
            else "")
    say(f"cage: {mesh.n_faces:,} faces, {mesh.n_vertices:,} vertices ({timings['cage']:.1f} s){also}")

    kept_points, kept_surface = _kept(points, surface, filled, hole_fill)
    targets = _targets(kept_points, kept_surface, max_points, seed, mesh.n_faces)
    t0 = time.perf_counter()
    is_cloud = not _has_mesh(surface)  # then the polish places on its points and is judged by scan -> surface
    cloud = targets if is_cloud else None
    method = _named_method(method, CLOUD_COVERAGE if is_cloud else MESH_COVERAGE)
    options = dict(method=method, regularization=regularization, max_steps=max_steps, tol=tol, polish=polish,
                   refits=refits, target_rms=target_rms, refinements=refinements, progress=progress, say=say,
                   cloud=cloud, scan=None if is_cloud else kept_surface)  # the term: onto the cleaned scan
    head, raced_compile = None, 0.0
    if len(choices) > 1:  # a race: both fitted `RACE_STEPS` iterations, the closer then fitted on
        race_steps = min(RACE_STEPS, max_steps)
        heads = [_fit_cage(mesh, positions, targets, method, regularization, race_steps, tol, progress, say, "race",
                           options["scan"])
                 for mesh, positions in choices]
        distances = [surface_distance(mesh, fit.positions, points, surface, hole_fill=hole_fill, seed=seed)
                     for (mesh, _), fit in zip(choices, heads)]
        errors = [_judged(d, is_cloud)[0] / d.diagonal if fit.successful else np.inf  # a failed fit loses
                  for d, fit in zip(distances, heads)]
        index = int(np.argmin(errors))
        say(f"kept the {'first' if index == 0 else 'second'} cage ({'scan -> surface' if is_cloud else 'symmetric'} "
            f"RMS after {race_steps} iterations {100 * errors[0]:.4f}% against {100 * errors[1]:.4f}%)")
        choices, head = [choices[index]], heads[index]
        raced_compile = heads[1 - index].compile_time
    initial_mesh, initial_positions = choices[0][0], np.asarray(choices[0][1], dtype=np.float64)
    mesh, fits, stages, last, plain = _fit_cage_and_polish(*choices[0], targets, filled, seed, head=head, **options)
    distance = None
    guard_time = 0.0
    if plain is not None:  # the polish must not take the surface farther from the scan
        t1 = time.perf_counter()
        distance = surface_distance(mesh, last.positions, points, surface, hole_fill=hole_fill, seed=seed)
        before = surface_distance(mesh, plain[0].positions, points, surface, hole_fill=hole_fill, seed=seed)
        if not polish_kept(before, distance, scan_only=is_cloud):
            (rms, largest), (polished_rms, polished_max) = (_judged(d, is_cloud) for d in (before, distance))
            say(f"kept the fit before the polish ({'scan -> surface' if is_cloud else 'symmetric'} RMS "
                f"{100 * rms / before.diagonal:.4f}% max {100 * largest / before.diagonal:.3f}% against "
                f"{100 * polished_rms / distance.diagonal:.4f}% / {100 * polished_max / distance.diagonal:.3f}% "
                f"polished)")
            (last, fits, stages), distance = plain, before
        guard_time = time.perf_counter() - t1
    # The guard's two measurements are metrics (one of them is the result's): they count there, not twice.
    timings["fit"] = time.perf_counter() - t0 - (guard_time if metrics else 0.0)
    if metrics:
        t0 = time.perf_counter()
        if distance is None:
            distance = surface_distance(mesh, last.positions, points, surface, hole_fill=hole_fill, seed=seed)
        timings["metrics"] = time.perf_counter() - t0 + guard_time
        say(f"metrics: {distance} ({timings['metrics']:.1f} s)")
    else:
        distance = None
    timings["total"] = time.perf_counter() - start
    return dataclasses.replace(
        last,
        n_iterations=sum(fit.n_iterations for fit in fits),
        mesh=mesh,
        initial_mesh=initial_mesh,
        initial_positions=initial_positions,
        compile_time=raced_compile + sum(fit.compile_time for fit in fits),
        stages=tuple(stages),
        surface_distance=distance,
        hole_fill=hole_fill,
        timings=timings,
    )


def polish_kept(before: SurfaceDistance, polished: SurfaceDistance, *, scan_only: bool = False) -> bool:
    """Whether the polished surface replaces the fit before the polish: its symmetric RMS at most `POLISH_RMS_SLACK`
    and its symmetric max at most `POLISH_MAX_SLACK` times the fit's.

    `scan_only`: compare the scan -> surface distances instead, for a point cloud without a mesh. Its surface ->
    scan distances go to the nearest point, biased up by the point spacing, which hides what the polish does: on
    Nefertiti's vertices alone the polish (toward the reconstructed surface, 0.14% RMS from the real one where
    the points are sparse) took the symmetric RMS measured against the scan mesh from 0.055% to 0.100%, while
    the symmetric RMS to the points changed little; its scan -> surface RMS went from 0.060% to 0.071%."""
    (rms, largest), (polished_rms, polished_max) = _judged(before, scan_only), _judged(polished, scan_only)
    return polished_rms <= POLISH_RMS_SLACK * rms and polished_max <= POLISH_MAX_SLACK * largest


def _judged(distance: SurfaceDistance, scan_only: bool) -> tuple[float, float]:
    """`(rms, max)` that `polish_kept` compares: scan -> surface with `scan_only`, else symmetric."""
    return (distance.to_surface_rms, distance.to_surface_max) if scan_only else (distance.rms, distance.max)


def _targets(points, surface, max_points, seed, n_faces) -> np.ndarray:
    """The points fitted: the scan's points; `max_points` samples of a larger scan (of its mesh if any); or, for a
    scan mesh with fewer than `MIN_POINTS_PER_FACE` points per cage face (the surface would wiggle between
    them), its points and area samples of its mesh, `2 x MIN_POINTS_PER_FACE` per cage face in all."""
    has_mesh = _has_mesh(surface)
    if has_mesh and len(points) < MIN_POINTS_PER_FACE * n_faces:
        import trimesh

        wanted = 2 * MIN_POINTS_PER_FACE * n_faces
        if max_points is not None:
            wanted = min(wanted, max_points)
        samples, _ = trimesh.sample.sample_surface(surface, int(max(wanted - len(points), 0)), seed=seed)
        return np.concatenate([points, np.asarray(samples, dtype=np.float64).reshape(-1, 3)])
    if max_points is None or len(points) <= max_points:
        return points
    if has_mesh:
        import trimesh

        samples, _ = trimesh.sample.sample_surface(surface, int(max_points), seed=seed)
        return np.asarray(samples, dtype=np.float64)
    rng = np.random.default_rng(seed)
    return points[np.sort(rng.choice(len(points), int(max_points), replace=False))]


def _named_method(method, coverage: float):
    """The fitting method: a method named by a string gets the surface -> scan term of weight `coverage`; a method
    given as such is kept as it is."""
    from ._fit.fit import METHODS  # the device part (this module imports without JAX)

    if isinstance(method, str) and method in METHODS:
        return METHODS[method](coverage=coverage)
    return method  # checked by fit_cage


def _fit_cage(mesh, positions, targets, method, regularization, max_steps, tol, progress, say, name, scan):
    """`fit_cage` with its progress line, `name` ("fit 1/2", "race", ...) leading it; `scan` the scan's triangles
    for the surface -> scan term (`None` for a point cloud)."""
    from ._fit.fit import fit_cage  # the device part, imported when a fit runs (this module imports without JAX)

    fit = fit_cage(mesh, positions, targets, method, regularization=regularization, max_steps=max_steps, tol=tol,
                   progress=progress is True, surface=scan)
    compiled = f", {fit.compile_time:.1f} s compiling" if fit.compile_time >= 0.05 else ""
    say(f"{name}: {mesh.n_vertices:,} vertices, {fit.n_iterations} iterations, RMS "
        f"{100 * fit.rms / fit.diagonal:.4f}% max {100 * fit.max_distance / fit.diagonal:.3f}% of the diagonal "
        f"({fit.stages[0].seconds:.1f} s{compiled}): {fit.message}")
    return fit


def _merged(done, more):
    """One `FitStage` of a fit `done` and the fit `more` that went on from it on the same cage."""
    return dataclasses.replace(
        done, rms=more.rms, max=more.max, n_iterations=done.n_iterations + more.n_iterations,
        seconds=done.seconds + more.seconds, compile_time=done.compile_time + more.compile_time, result=more.result)


def _continued(head, fit):
    """One `FitResult` of a raced fit `head` and its continuation `fit`: the iterations, times and records of both
    (one stage)."""
    return dataclasses.replace(fit, history=_joined(head.history, fit.history),
                               n_iterations=head.n_iterations + fit.n_iterations,
                               compile_time=head.compile_time + fit.compile_time,
                               stages=(_merged(head.stages[0], fit.stages[0]),))


def _fit_cage_and_polish(mesh, positions, targets, filled, seed, *, method, regularization, max_steps, tol, polish,
                         refits, target_rms, refinements, progress, say, cloud, scan, head=None):
    """Stages 3 and 4 of the module docs on one cage: `(mesh, fits, stages, last, plain)`, `last` the `FitResult`
    with the polished positions and `plain` the `(last, fits, stages)` of the fit before the polish (`None` without
    a polish); `cloud` the points of a point cloud (the polish places on them, `filled` being their
    reconstruction), else `None`; `head` the first `RACE_STEPS` iterations of the first fit, already run (its
    continuation starts from its cage, with the smoothness weight and the iterations left)."""
    stages, fits = [], []
    for stage in range(refinements + 1):
        if stage > 0:
            mesh, positions = subdivide(mesh, fits[-1].positions, 1)
        weights = regularization if stage == 0 else dataclasses.replace(regularization, initial_smoothness=None)
        name = f"fit {stage + 1}/{refinements + 1}"
        if stage == 0 and head is not None:
            fit = head  # go on unless it stopped before its last iteration, or met the target already
            reached = target_rms is not None and head.rms <= target_rms * head.diagonal
            if head.successful and not reached and RACE_STEPS <= head.n_iterations < max_steps:
                carried = dataclasses.replace(  # the smoothness continuation goes on where the race left it
                    regularization, initial_smoothness=regularization.smoothness_at(head.n_iterations))
                fit = _continued(head, _fit_cage(mesh, head.positions, targets, method, carried,
                                                 max_steps - head.n_iterations, tol, progress, say, name, scan))
        else:
            fit = _fit_cage(mesh, positions, targets, method, weights, max_steps, tol, progress, say, name, scan)
        fits.append(fit)
        stages.extend(fit.stages)
        if not fit.successful or (target_rms is not None and fit.rms <= target_rms * fit.diagonal):
            break
    last, plain = fits[-1], None
    if polish and filled is not None and last.successful:
        plain = (last, list(fits), list(stages))
        final = dataclasses.replace(regularization, initial_smoothness=None)
        for round_ in range(refits + 1):
            t1 = time.perf_counter()
            last = dataclasses.replace(last, positions=fit_limit_to_surface(
                mesh, last.positions, filled, iterations=polish, seed=seed + round_, points=cloud, closest=True))
            say(f"polish: {polish} symmetric placement step(s) ({time.perf_counter() - t1:.1f} s)")
            if round_ == refits:
                break
            fit = _fit_cage(mesh, last.positions, targets, method, final, min(max_steps, REFIT_STEPS), tol, progress,
                            say, f"refit {round_ + 1}/{refits}", scan)
            fits.append(fit)
            # The refit is part of the last cage's stage (`stages` has one entry per cage).
            stages[-1] = _merged(stages[-1], fit.stages[0])
            last = dataclasses.replace(fit, history=_joined(last.history, fit.history))
            if not fit.successful:
                break
    return mesh, fits, stages, last, plain


def _joined(first, second):
    """One `FitHistory` of a fit and its refit: the refit's records (its first is the polished cage) follow the
    fit's, its times offset by the fit's."""
    offset = float(first.time[-1]) if len(first.time) else 0.0
    joined = {f.name: np.concatenate([np.asarray(getattr(first, f.name)), np.asarray(getattr(second, f.name))])
              for f in dataclasses.fields(first)}
    joined["time"] = np.concatenate([np.asarray(first.time), offset + np.asarray(second.time)])
    return type(first)(**joined)


def _kept(points, surface, filled, hole_fill):
    """`(points, surface)` to fit: for a scan mesh, the cleaned surface (without the patches over holes) and the
    points on it, so that the parts `scan_surface` dropped (small components, faces on non-manifold edges) are
    not fitted; otherwise the scan's own."""
    if filled is None or not _has_mesh(surface):
        return points, surface
    import trimesh
    from scipy.spatial import cKDTree

    n_kept = len(filled.faces) - (0 if hole_fill is None else len(hole_fill.faces))
    cleaned = trimesh.Trimesh(filled.vertices, np.asarray(filled.faces)[:n_kept], process=False)
    cleaned.remove_unreferenced_vertices()
    distance, _ = cKDTree(np.asarray(cleaned.vertices)).query(points, workers=-1)
    on = distance <= 1e-9 * float(np.linalg.norm(np.ptp(points, axis=0)))
    if on.all():
        return points, surface
    return (points[on] if on.sum() >= 4 else points), cleaned


def _has_mesh(surface) -> bool:
    """Whether the scan's `surface` is a mesh with faces (else the scan is a point cloud)."""
    return surface is not None and len(getattr(surface, "faces", ())) > 0


def _reporter(progress) -> Callable[[str], None]:
    """`say(line)`: `progress` itself when it is a callable, else a line on stderr when it is a terminal."""
    if callable(progress):
        return progress
    enabled = bool(progress) and _isatty(sys.stderr)

    def say(line: str) -> None:
        if enabled:
            print(f"ccjax: {line}", file=sys.stderr, flush=True)

    return say


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False
