"""Fitting under stress: gross outliers, noise, a missing region of the scan, a far start, NaN targets.

    python benchmarks/bench_stress.py                      # every case, seeds 0..4
    python benchmarks/bench_stress.py --cases outliers --seeds 0 1 2 --points 3000 --losses cauchy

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
- `missing`: every point within 25% of the diagonal of one point removed (a hole in the scan); the error
  counts the unconstrained surface over the hole, so only the stopping reason is checked (`bound` empty).
- `far`: the start shifted by 30% of the diagonal and scaled by 0.6 (only the stopping reason is checked).

`bound` is the largest `ratio` the issue accepts and whether the fit met it (`huber` is not redescending:
every gross outlier keeps a pull of one scale, so it is reported, not bound to meet it).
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
from helpers import diagonal, outliers, perturbed  # noqa: E402

CASES = ("outliers", "noise", "missing", "far")


def error(mesh, positions, clean_points, surface) -> float:
    return ccjax.surface_distance(mesh, positions, clean_points, surface).relative()["rms"]


def stopped(result) -> str:
    """The name of the `ccjax.RESULTS` member a fit stopped with."""
    names = ("converged", "max_iterations", "stalled", "fit_diverged", "fit_nonfinite")
    return next((name for name in names if result.result == getattr(ccjax.RESULTS, name)), result.message[:30])


def fit(mesh, start, points, **options):
    t0 = time.perf_counter()
    result = ccjax.fit_cage(mesh, start, points, ccjax.Lifted(**options), progress=False, throw=False)
    return result, time.perf_counter() - t0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", nargs="*", default=list(CASES), choices=CASES)
    parser.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2, 3, 4])
    parser.add_argument("--points", type=int, default=3000)
    parser.add_argument("--losses", nargs="*", default=["cauchy", "huber"], choices=["cauchy", "huber"])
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
        rows.append([seed, "clean", "none", stopped(clean), clean.n_iterations, base, 1.0, "", seconds])
        print(rows[-1], flush=True)

        def report(case, loss, result, seconds, bound=None):
            e = error(mesh, result.positions, clean_points, surface)
            within = "" if bound is None else f"{bound:.2f} {'yes' if e / base <= bound else 'NO'}"
            rows.append([seed, case, loss, stopped(result), result.n_iterations, e, e / base,
                         within, seconds])
            print(rows[-1], flush=True)

        if "outliers" in args.cases:
            noisy, _ = outliers(clean_points, 0.05, seed)
            for loss in args.losses:
                bound = 2.0 if loss == "cauchy" else None
                report("outliers 5%", loss, *fit(mesh, start, noisy, robust=loss), bound=bound)
                report("outliers 5% warm", loss, *fit(mesh, clean.positions, noisy, robust=loss), bound=bound)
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
        ["seed", "case", "robust", "stopped", "iterations", "error", "ratio", "bound", "s"],
        rows,
    )
    summary = {}
    for row in rows:
        summary.setdefault((row[1], row[2]), []).append(row)
    print_table(
        f"Over seeds {args.seeds}",
        ["case", "robust", "ratio min", "ratio max", "stopped", "met bound"],
        [[case, loss, min(r[6] for r in group), max(r[6] for r in group),
          " ".join(sorted({r[3] for r in group})), f"{sum(r[7].endswith('yes') for r in group)}/{len(group)}"
          if group[0][7] else ""] for (case, loss), group in summary.items()],
    )
    print(machine_line())
    return 0


if __name__ == "__main__":
    sys.exit(main())
