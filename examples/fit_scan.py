"""Fit a Catmull-Clark control cage to a scan: the job ccjax is for.

With no arguments it uses only bundled, public-domain data: Keenan Crane's Spot cage and 20,000 points
sampled on Spot's surface. It starts from the cage smoothed and perturbed by noise of 2% of the bounding-box
diagonal, fits it with the lifted Levenberg-Marquardt method, and writes to `--out` (default
`fit_scan_output/`):

- `fitted_cage.obj`: the fitted control cage (same topology as the input cage);
- `fitted_surface.obj`: its limit surface, refined 3 times and triangulated;
- `fit.png`: target, initial and fitted surfaces side by side with an error colour map, and the
  convergence curve.

Other scans: `python examples/fit_scan.py --scan bunny.ply --cage sphere` starts from a quad sphere of
486 faces stretched around the scan (`--cage my_cage.obj` uses your own cage as the start).

Runs in about a minute on 2 CPU cores (most of it compiling the solver once).
"""

import argparse
import os
import time

import numpy as np

import ccjax


def perturbed_start(mesh, positions, diagonal, *, noise=0.02, smoothing=3, seed=0):
    """The cage smoothed (`smoothing` umbrella steps of 1/2) and shifted by Gaussian noise of RMS `noise x diag`."""
    a, b = mesh.edges[:, 0], mesh.edges[:, 1]
    degree = np.maximum(np.bincount(mesh.edges.ravel(), minlength=mesh.n_vertices), 1)[:, None]
    start = np.asarray(positions, dtype=np.float64).copy()
    for _ in range(smoothing):  # umbrella smoothing: halfway toward the mean of the edge neighbours
        total = np.zeros_like(start)
        np.add.at(total, a, start[b])
        np.add.at(total, b, start[a])
        start = 0.5 * start + 0.5 * total / degree
    rng = np.random.default_rng(seed)
    return start + noise * diagonal * rng.standard_normal(start.shape) / np.sqrt(3.0)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scan", default="spot", help="a scan file, or the bundled 'spot' (default)")
    parser.add_argument("--cage", default=None, help="an OBJ cage, 'spot', or 'sphere' (default: spot for the "
                        "bundled scan, sphere otherwise)")
    parser.add_argument("--points", type=int, default=None, help="sample this many points on a mesh scan")
    parser.add_argument("--method", choices=["lifted", "closest_point"], default="lifted")
    parser.add_argument("--robust", choices=["huber", "cauchy"], default=None)
    parser.add_argument("--out", default="fit_scan_output", help="output folder")
    parser.add_argument("--coverage", type=float, default=0.0, help="weight of the surface -> scan term")
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)

    if args.scan == "spot" and not os.path.exists(args.scan):
        points, surface = ccjax.bundled_scan("spot")
    else:
        points, surface = ccjax.load_scan(args.scan, n_points=args.points)
    diagonal = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    cage = args.cage or ("spot" if args.scan == "spot" else "sphere")
    if cage == "sphere":
        mesh, start = ccjax.enclosing_sphere_cage(points, n=9)
    else:
        mesh, positions = ccjax.bundled_cage("spot") if cage == "spot" else ccjax.load_obj(cage)
        start = perturbed_start(mesh, positions, diagonal)
    print(f"scan: {len(points):,} points, diagonal {diagonal:.4g}; cage: {mesh}")
    print(f"start: {ccjax.surface_distance(mesh, start, points, surface)}")

    t0 = time.perf_counter()
    method = (ccjax.Lifted if args.method == "lifted" else ccjax.ClosestPoint)(robust=args.robust, coverage=args.coverage)
    result = ccjax.fit_cage(mesh, start, points, method)
    elapsed = time.perf_counter() - t0
    print(result.summary())
    distance = ccjax.surface_distance(mesh, result.positions, points, surface)
    print(f"fitted in {elapsed:.1f} s: {distance}")

    ccjax.save_obj(os.path.join(args.out, "fitted_cage.obj"), mesh, result.positions)
    ccjax.limit_surface_mesh(mesh, result.positions, levels=3).export(os.path.join(args.out, "fitted_surface.obj"))
    try:
        picture = ccjax.plot_fit(
            os.path.join(args.out, "fit.png"), mesh, start, result, points, surface,
            title=f"{args.method} fit: symmetric RMS {100 * distance.relative()['rms']:.3f}% of the diagonal "
            f"in {elapsed:.0f} s",
        )
        print(f"wrote {picture}")
    except ImportError as error:
        print(f"no picture: {error}")
    print(f"wrote {args.out}/fitted_cage.obj and {args.out}/fitted_surface.obj")
    return result, distance


if __name__ == "__main__":
    main()
