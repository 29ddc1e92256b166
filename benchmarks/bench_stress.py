"""Fitting under stress: gross outliers, noise, a missing region of the scan, a far start, NaN targets.

    python benchmarks/bench_stress.py                      # every case, seeds 0..4
    python benchmarks/bench_stress.py --cases outliers --seeds 0 1 2 --points 3000

Setup (issue 13): Crane's Spot cage, `--points` points sampled on the bundled Spot surface, the start smoothed
and perturbed (3 umbrella steps, Gaussian noise of 2% of the diagonal). Every fit runs `ccjax.Lifted` with its
default options except the robust loss named. The error of a fit is the symmetric RMS distance between its
limit surface and the *clean* target surface (`surface_distance` against the clean points and Spot's mesh),
relative to the diagonal; `ratio` divides it by the clean-data fit's error from the same start.

- `outliers`: 5% of the points replaced by uniform points in the bounding box grown by 20% (farther than 1% of
  the diagonal from the surface), fitted with `robust="cauchy"` and `robust="huber"`; also started from the
  clean fit (`warm`).
- `noise`: Gaussian noise of 0.5% of the diagonal on every point, least squares; the bound is
  `2 x sqrt(clean^2 + floor^2)`, `floor = sigma sqrt(p / n)` the least-squares noise floor of `n` points for
  `p = 3 V` cage unknowns.
- `missing`: every point within 25% of the diagonal of one point removed (a hole in the scan).
- `far`: the start shifted by 30% of the diagonal and scaled by 0.6.
"""

import argparse
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

import ccjax  # noqa: E402
from _common import machine_line, print_table  # noqa: E402
from helpers import diagonal, perturbed  # noqa: E402

CASES = ("outliers", "noise", "missing", "far")


def outliers(points, fraction, seed):
    """`points` with `fraction` of them replaced by uniform points of the grown bounding box, off the surface."""
    rng = np.random.default_rng(seed)
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = 0.2 * (hi - lo)
    out = points.copy()
    index = rng.choice(len(points), int(round(fraction * len(points))), replace=False)
    from scipy.spatial import cKDTree

    tree, diag = cKDTree(points), diagonal(points)
    replaced = []
    while len(replaced) < len(index):
        candidates = rng.uniform(lo - pad, hi + pad, size=(4 * len(index), 3))
        replaced += list(candidates[tree.query(candidates)[0] > 0.01 * diag])
    out[index] = np.asarray(replaced[: len(index)])
    return out, index


def error(mesh, positions, clean_points, surface) -> float:
    return ccjax.surface_distance(mesh, positions, clean_points, surface).relative()["rms"]


def fit(mesh, start, points, **options):
    t0 = time.perf_counter()
    result = ccjax.fit_cage(mesh, start, points, ccjax.Lifted(**options), progress=False, throw=False)
    return result, time.perf_counter() - t0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", nargs="*", default=list(CASES), choices=CASES)
    parser.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2, 3, 4])
    parser.add_argument("--points", type=int, default=3000)
    args = parser.parse_args(argv)
    mesh, cage = ccjax.bundled_cage("spot")
    _, surface = ccjax.bundled_scan("spot")
    rows = []
    for seed in args.seeds:
        clean_points = ccjax.sample_surface(surface, args.points, seed=100 + seed)
        diag = diagonal(clean_points)
        start = perturbed(mesh, cage, diag, seed=seed)
        clean, seconds = fit(mesh, start, clean_points)
        base = error(mesh, clean.positions, clean_points, surface)
        rows.append([seed, "clean", "none", clean.message[:30], clean.n_iterations, base, 1.0, seconds])
        print(rows[-1], flush=True)

        def report(case, loss, result, seconds, bound=2.0):
            e = error(mesh, result.positions, clean_points, surface)
            rows.append([seed, case, loss, result.message[:30], result.n_iterations, e, e / base, seconds])
            print(rows[-1], "bound", bound, flush=True)

        if "outliers" in args.cases:
            noisy, _ = outliers(clean_points, 0.05, seed)
            for loss in ("cauchy", "huber"):
                report("outliers 5%", loss, *fit(mesh, start, noisy, robust=loss))
                report("outliers 5% warm", loss, *fit(mesh, clean.positions, noisy, robust=loss))
        if "noise" in args.cases:
            rng = np.random.default_rng(seed)
            sigma = 0.005 * diag
            noisy = clean_points + rng.normal(scale=sigma / np.sqrt(3), size=clean_points.shape)
            floor = (sigma / diag) * np.sqrt(3 * mesh.n_vertices / args.points)
            report("noise 0.5%", "none", *fit(mesh, start, noisy), bound=2 * np.hypot(1, floor / base))
        if "missing" in args.cases:
            centre = clean_points[np.random.default_rng(seed).integers(len(clean_points))]
            keep = np.linalg.norm(clean_points - centre, axis=1) > 0.25 * diag
            report("missing region", "none", *fit(mesh, start, clean_points[keep]))
        if "far" in args.cases:
            far = (start - start.mean(axis=0)) * 0.6 + start.mean(axis=0) + 0.3 * diag / np.sqrt(3)
            report("far start", "none", *fit(mesh, far, clean_points))
    print_table(
        f"Fits under stress (Spot, {args.points} points, Lifted; error: symmetric RMS to the clean surface, "
        "relative to the diagonal)",
        ["seed", "case", "robust", "stopped", "iterations", "error", "ratio", "s"],
        rows,
    )
    print(machine_line())
    return 0


if __name__ == "__main__":
    sys.exit(main())
