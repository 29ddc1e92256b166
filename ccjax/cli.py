"""The `ccjax` command line: `subdivide`, `info`, `fit` (and more subcommands as they land).

The `ccjax` program turns on JAX's persistent compilation cache: compiled XLA programs are kept in
`$CCJAX_CACHE_DIR` (default `$XDG_CACHE_HOME/ccjax/jax`, i.e. `~/.cache/ccjax/jax`), so a second run of the
same command on meshes of the same topology skips most of its compile time. `--no-cache` or
`CCJAX_NO_CACHE=1` turns it off; a directory set through JAX's own `JAX_COMPILATION_CACHE_DIR` is kept. In
Python, `enable_compilation_cache()` does the same for a script or notebook.
"""

import argparse
import os
import sys

import numpy as np

__all__ = ["compilation_cache_dir", "enable_compilation_cache", "main"]


def compilation_cache_dir() -> str:
    """Where the CLI keeps JAX's persistent compilation cache (`$CCJAX_CACHE_DIR`, else the user cache dir)."""
    if os.environ.get("CCJAX_CACHE_DIR"):
        return os.environ["CCJAX_CACHE_DIR"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "ccjax", "jax")


def enable_compilation_cache(directory: str | None = None) -> str:
    """Turns on JAX's persistent compilation cache for this process, caching every compilation.

    Before JAX is imported this only sets JAX's environment variables (commands that never touch JAX do not
    import it); afterwards it updates `jax.config`. A cache directory already configured for JAX is kept.

    **Returns:** the cache directory in use.
    """
    directory = os.environ.get("JAX_COMPILATION_CACHE_DIR") or directory or compilation_cache_dir()
    settings = {
        "jax_compilation_cache_dir": directory,
        "jax_persistent_cache_min_compile_time_secs": 0.0,  # the operator's compiles take 0.1-0.5 s each
        "jax_persistent_cache_min_entry_size_bytes": 0,
    }
    if "jax" in sys.modules:  # already imported (the CLI module itself stays JAX-free)
        for name, value in settings.items():
            sys.modules["jax"].config.update(name, value)
    else:
        for name, value in settings.items():
            os.environ.setdefault(name.upper(), str(value))
    return directory


def _fail(message: str) -> int:
    print(f"ccjax: error: {message}", file=sys.stderr)
    return 2


def _load_cage(path: str, boundary: str | None = None):
    import ccjax

    if not os.path.exists(path) and path in ccjax.BUNDLED_CAGES:
        return ccjax.bundled_cage(path, boundary=boundary)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no such file: {path} (bundled cages: {', '.join(ccjax.BUNDLED_CAGES)})")
    if not path.lower().endswith(".obj"):
        raise ValueError(f"{path}: control cages must be OBJ files (polygons and OpenSubdiv tags)")
    return ccjax.load_obj(path, boundary=boundary)


def cmd_subdivide(args) -> int:
    import ccjax

    mesh, positions = _load_cage(args.input, args.boundary)
    if args.limit:
        refined_mesh = ccjax.hierarchy(mesh, args.levels).mesh
        refined = np.asarray(ccjax.limit_operator(mesh, levels=args.levels).positions(positions), dtype=np.float64)
    else:
        refined_mesh, refined = ccjax.subdivide(mesh, positions, args.levels)
    ccjax.save_obj(args.output, refined_mesh, refined)
    kind = "limit positions" if args.limit else "positions"
    print(
        f"{args.input}: {mesh.n_vertices} vertices, {mesh.n_faces} faces -> level {args.levels}: "
        f"{refined_mesh.n_vertices} vertices, {refined_mesh.n_faces} quads ({kind}) written to {args.output}"
    )
    return 0


def cmd_info(args) -> int:
    import ccjax

    mesh, positions = _load_cage(args.input, args.boundary)
    print(describe(mesh, positions, args.input))
    return 0


def describe(mesh, positions, name: str = "mesh") -> str:
    """A human summary of a cage: counts, face sizes, valences, boundaries, tags."""
    sizes = np.bincount(mesh.face_sizes)
    used = mesh.vertex_n_faces > 0
    valence = mesh.vertex_valence
    interior = used & ~mesh.is_boundary_vertex
    extraordinary = interior & (valence != 4)
    lo, hi = positions.min(axis=0), positions.max(axis=0)
    lines = [
        f"{name}",
        f"  vertices: {mesh.n_vertices} ({np.count_nonzero(~used)} unused), faces: {mesh.n_faces}, edges: {mesh.n_edges}",
        "  face sizes: " + ", ".join(f"{count} x {size}" for size, count in enumerate(sizes) if count),
        "  valences: "
        + ", ".join(f"{count} x {v}" for v, count in enumerate(np.bincount(valence[used])) if count),
        f"  extraordinary interior vertices: {np.count_nonzero(extraordinary)}",
        f"  boundary edges: {np.count_nonzero(mesh.is_boundary_edge)}, boundary vertices: "
        f"{np.count_nonzero(mesh.is_boundary_vertex)}, boundary rule: {mesh.boundary}",
        f"  creases: {np.count_nonzero(mesh.edge_sharpness)} edges, corners: "
        f"{np.count_nonzero(mesh.vertex_sharpness)}, holes: {np.count_nonzero(mesh.holes)}, "
        f"crease method: {mesh.crease_method}, triangles: {mesh.triangle_rule}",
        f"  bounding box: {np.round(lo, 6).tolist()} .. {np.round(hi, 6).tolist()} "
        f"(diagonal {np.linalg.norm(hi - lo):.6g})",
        f"  Ptex charts: {mesh.n_ptex_faces}",
    ]
    return "\n".join(lines)


def _load_fit_cage(spec: str, boundary: str | None, scan_points):
    """The cage of `ccjax fit`: an OBJ file, a bundled cage name, or `sphere[:N]` (a quad sphere around the scan)."""
    import ccjax

    if not os.path.exists(spec) and (spec == "sphere" or spec.startswith("sphere:")):
        n = spec.partition(":")[2] or "9"
        if not n.isdigit() or int(n) < 1:
            raise ValueError(f"cage {spec!r}: use sphere or sphere:N with N >= 1 (6 N^2 quads)")
        return ccjax.enclosing_sphere_cage(scan_points, int(n))
    return _load_cage(spec, boundary)


def _load_fit_scan(spec: str, n_points: int | None):
    import ccjax

    if not os.path.exists(spec) and spec in ccjax.BUNDLED_SCANS:
        points, surface = ccjax.bundled_scan(spec)
        if n_points is not None:
            points = ccjax.sample_surface(surface, n_points) if surface is not None else points[:n_points]
        return points, surface
    if not os.path.exists(spec):
        raise FileNotFoundError(f"no such file: {spec} (bundled scans: {', '.join(ccjax.BUNDLED_SCANS)})")
    return ccjax.load_scan(spec, n_points=n_points)


def cmd_fit(args) -> int:
    """`ccjax fit SCAN -o CAGE.obj [--faces N] [--cage CAGE.obj]` builds a cage for the scan (unless given) and
    fits it (`fit_scan`); `ccjax fit CAGE SCAN -o FITTED.obj` fits the cage given (`fit_cage`)."""
    if len(args.inputs) > 2:
        return _fail(f"fit takes SCAN or CAGE SCAN, got {len(args.inputs)} inputs: {' '.join(args.inputs)}")
    if len(args.inputs) == 2 and args.cage is not None:
        return _fail("give the cage either as --cage or as the first input, not both")
    if args.plot:
        try:
            import matplotlib  # noqa: F401  (fail before a long fit, not after it)
        except ImportError:
            return _fail("--plot needs matplotlib, an optional dependency: pip install 'ccjax[plot]'")
    if len(args.inputs) == 1:
        args.scan = args.inputs[0]
        return _cmd_fit_scan(args)
    args.cage, args.scan = args.inputs
    return _cmd_fit_cage(args)


def _fit_options(args) -> dict:
    """`tol` and `max_steps` where given on the command line; the others are left to the fit's own defaults
    (`fit_scan`, the SCAN form: 1e-5 and 60; `fit_cage`, the CAGE SCAN form: 1e-4 and 40)."""
    return {name: value for name, value in (("tol", args.tol), ("max_steps", args.max_steps)) if value is not None}


def _fit_method(args):
    import ccjax

    if args.robust == "none" and args.coverage is None:
        return args.method  # by name: the fit's defaults (`fit_scan` adds the surface -> scan term)
    robust = None if args.robust == "none" else args.robust
    coverage = {} if args.coverage is None else {"coverage": args.coverage}
    return (ccjax.Lifted if args.method == "lifted" else ccjax.ClosestPoint)(robust=robust, **coverage)


class _Failure(Exception):
    """A command-line input that cannot be read: its message is what `ccjax` prints before exiting with 2."""


def _read_scan(args):
    """`(points, surface)` of `args.scan`, or a `_Failure` naming what is wrong with it."""
    import ccjax

    try:
        return _load_fit_scan(args.scan, args.points)
    except (FileNotFoundError, IsADirectoryError, PermissionError) as error:
        raise _Failure(str(error)) from error
    except (ccjax.InputError, ValueError) as error:
        raise _Failure(f"scan: {error}") from error


def _read_cage(args, points):
    """`(mesh, positions)` of `args.cage`, or a `_Failure` naming what is wrong with it."""
    import ccjax

    try:
        return _load_fit_cage(args.cage, args.boundary, points)
    except (FileNotFoundError, IsADirectoryError, PermissionError) as error:
        raise _Failure(str(error)) from error
    except (ccjax.TopologyError, ccjax.ObjParseError, ccjax.InputError, ValueError) as error:
        raise _Failure(f"cage {args.cage}: {error}") from error


def _cmd_fit_scan(args) -> int:
    """`ccjax fit SCAN -o CAGE.obj`: `fit_scan` with a line per stage."""
    import ccjax

    if args.faces < 8:
        return _fail(f"--faces must be at least 8, got {args.faces}")
    try:
        points, surface = _read_scan(args)
    except _Failure as failure:
        return _fail(str(failure))
    cage = None
    if args.cage is not None:
        try:
            cage = _read_cage(args, points)
        except _Failure as failure:
            return _fail(str(failure))
    start = (f"the cage {args.cage} ({cage[0].n_vertices} vertices, {cage[0].n_faces} faces)" if cage is not None
             else f"a cage of about {args.faces} faces built from the scan")
    print(f"fitting {start} to {args.scan} ({len(points):,} points)", flush=True)
    regularization = ccjax.Regularization() if args.smoothness is None else ccjax.Regularization(args.smoothness)
    options = _fit_options(args)
    try:
        result = ccjax.fit_scan(
            (points, surface), args.faces, cage=cage, refinements=args.refinements, close_holes=not args.keep_holes,
            method=_fit_method(args), regularization=regularization, progress=lambda line: print(line, flush=True),
            **({} if args.points is None else {"max_points": None}), **options,
        )
    except ccjax.FitError as error:
        return _fail(str(error))
    except (ccjax.InputError, ValueError, TypeError) as error:
        return _fail(f"fit: {error}")
    except ImportError as error:
        return _fail(str(error))
    ccjax.save_obj(args.output, result.mesh, result.positions)
    print(result.summary())
    print(f"fitted cage ({result.mesh.n_vertices} vertices, {result.mesh.n_faces} faces) written to {args.output}")
    if args.refined:
        refined = ccjax.limit_surface_mesh(result.mesh, result.positions, args.refined_levels)
        refined.export(args.refined)
        print(f"limit surface (level {args.refined_levels}, {len(refined.faces):,} triangles) written to {args.refined}")
    if args.plot:
        ccjax.plot_fit(args.plot, result.initial_mesh, result.initial_positions, result, points, surface,
                       title=f"ccjax fit {args.scan} --faces {args.faces}")
        print(f"picture written to {args.plot}")
    return 0


def _cmd_fit_cage(args) -> int:
    """`ccjax fit CAGE SCAN -o FITTED.obj`: fits the cage's limit surface to the scan."""
    import ccjax

    try:
        points, surface = _read_scan(args)
    except _Failure as failure:
        return _fail(str(failure))
    try:
        mesh, positions = _read_cage(args, points)
    except _Failure as failure:
        return _fail(str(failure))
    regularization = ccjax.Regularization() if args.smoothness is None else ccjax.Regularization(args.smoothness)
    print(
        f"fitting {args.cage} ({mesh.n_vertices} vertices, {mesh.n_faces} faces) to {args.scan} "
        f"({len(points):,} points) with method={args.method}, levels={args.levels}",
        flush=True,
    )
    options = _fit_options(args)
    try:
        triangles = surface if surface is not None and len(getattr(surface, "faces", ())) else None
        result = ccjax.fit_cage(
            mesh, positions, points, _fit_method(args), levels=args.levels, regularization=regularization,
            progress=not args.no_progress, surface=triangles, **options,
        )
    except ccjax.FitError as error:
        return _fail(str(error))
    except (ccjax.InputError, ValueError, TypeError) as error:
        return _fail(f"fit: {error}")
    except NotImplementedError as error:
        return _fail(f"not supported: cage {args.cage}: {error}")
    ccjax.save_obj(args.output, mesh, result.positions)
    print(result.summary())
    distance = ccjax.surface_distance(mesh, result.positions, points, surface)
    print(f"limit surface vs scan: {distance}")
    print(f"fitted cage written to {args.output}")
    if args.refined:
        refined = ccjax.limit_surface_mesh(mesh, result.positions, args.refined_levels)
        refined.export(args.refined)
        print(f"limit surface (level {args.refined_levels}, {len(refined.faces):,} triangles) written to {args.refined}")
    if args.plot:
        ccjax.plot_fit(args.plot, mesh, positions, result, points, surface, title=f"ccjax fit {args.cage} {args.scan}")
        print(f"picture written to {args.plot}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ccjax", description="Differentiable Catmull-Clark subdivision surfaces.")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--no-cache", action="store_true",
                        help="do not use JAX's persistent compilation cache (also CCJAX_NO_CACHE=1; the cache "
                        "lives in $CCJAX_CACHE_DIR, default ~/.cache/ccjax/jax)")
    sub = parser.add_subparsers(dest="command", required=True)
    boundary = dict(choices=["edge_only", "edge_and_corner", "none"], default=None,
                    help="override the file's boundary interpolation")

    p = sub.add_parser("subdivide", help="refine a control cage (OBJ) and write the refined mesh (OBJ)",
                       parents=[common])
    p.add_argument("input", help="an OBJ file, or the name of a bundled cage (spot)")
    p.add_argument("output")
    p.add_argument("--levels", type=int, default=2)
    p.add_argument("--limit", action="store_true", help="write limit positions of the refined vertices")
    p.add_argument("--boundary", **boundary)
    p.set_defaults(func=cmd_subdivide)

    p = sub.add_parser("info", help="describe a control cage: counts, valences, boundaries, tags, problems",
                       parents=[common])
    p.add_argument("input")
    p.add_argument("--boundary", **boundary)
    p.set_defaults(func=cmd_info)

    p = sub.add_parser(
        "fit",
        parents=[common],
        help="fit a Catmull-Clark control cage to a scan (PLY, OBJ, OFF, STL, XYZ, NPZ) and write the cage",
        description="Fit a Catmull-Clark control cage to a scan: `ccjax fit SCAN -o CAGE.obj [--faces N]` builds "
        "a cage from the scan and fits its limit surface; `ccjax fit CAGE SCAN -o FITTED.obj` (or --cage "
        "CAGE) fits a cage you give. Try it with the bundled data: ccjax fit nefertiti -o nefertiti_cage.obj "
        "--plot nefertiti_fit.png",
    )
    p.add_argument("inputs", nargs="+", metavar="[CAGE] SCAN",
                   help="the target: a .ply/.obj/.off/.stl/.xyz/.npz file or a bundled scan (nefertiti, spot-points); "
                   "optionally preceded by the starting cage: an OBJ file, a bundled cage (spot), or sphere[:N] (a "
                   "6 N^2-quad sphere around the scan, N = 9 by default)")
    p.add_argument("-o", "--output", required=True, help="where to write the fitted cage (OBJ)")
    p.add_argument("--faces", type=int, default=1000,
                   help="SCAN form: the budget of cage faces (default 1000; a closed quad cage has about as many "
                   "vertices, a mixed cage of quads and triangles about 0.83 times as many)")
    p.add_argument("--cage", default=None, help="SCAN form: start from this cage instead of building one")
    p.add_argument("--refinements", type=int, default=None,
                   help="SCAN form: coarse-to-fine steps (fit a cage of faces/4^k faces, refine it k times and refit; "
                   "default 0)")
    p.add_argument("--keep-holes", action="store_true",
                   help="SCAN form: the cage's boundaries follow the scan's holes (default: small holes are closed)")
    p.add_argument("--method", choices=["lifted", "closest_point"], default="lifted")
    p.add_argument("--levels", type=int, default=2,
                   help="CAGE SCAN form: refinement level of the KD-tree / smoothness surface")
    p.add_argument("--max-steps", type=int, default=None,
                   help="most outer iterations (default: fit_scan's 60 in the SCAN form, --cage included; fit_cage's 40 "
                        "in the CAGE SCAN form)")
    p.add_argument("--tol", type=float, default=None,
                   help="convergence tolerance relative to the scan's diagonal (default: fit_scan's 1e-5 in the SCAN "
                        "form, --cage included; fit_cage's 1e-4 in the CAGE SCAN form)")
    p.add_argument("--robust", choices=["none", "huber", "cauchy"], default="none", help="robust loss for outliers")
    p.add_argument("--smoothness", type=float, default=None,
                   help="constant smoothness weight (default: 0.1 decaying to 0.001)")
    p.add_argument("--coverage", type=float, default=None,
                   help="weight of the fit's surface -> scan term (pulls the surface onto the scan's triangles, or "
                        "toward a point cloud's points, where the points leave it free); default in the SCAN form "
                        "without --robust: 0.05 for a mesh, 0.1 for a point cloud; else 0")
    p.add_argument("--points", type=int, default=None,
                   help="sample this many points on a mesh scan (or subsample a point cloud)")
    p.add_argument("--refined", default=None, help="also write the fitted limit surface, triangulated (OBJ/PLY)")
    p.add_argument("--refined-levels", type=int, default=3, help="refinement level of --refined (default 3)")
    p.add_argument("--plot", default=None, help="save a PNG of target, initial and fitted surfaces (needs matplotlib)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (it is off anyway when not a terminal)")
    p.add_argument("--boundary", **boundary)
    p.set_defaults(func=cmd_fit)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Runs the command line `argv` (default `sys.argv[1:]`). Run as a program (no `argv`), it turns on JAX's
    persistent compilation cache unless `--no-cache` or `CCJAX_NO_CACHE=1`; called from Python with an `argv`,
    it leaves JAX's configuration alone."""
    args = build_parser().parse_args(argv)
    if getattr(args, "levels", 0) is not None and getattr(args, "levels", 0) < 0:
        return _fail("--levels must be >= 0")
    if argv is None and not args.no_cache and os.environ.get("CCJAX_NO_CACHE", "") in ("", "0"):
        enable_compilation_cache()
    import ccjax

    try:
        return args.func(args)
    except (FileNotFoundError, IsADirectoryError, PermissionError) as error:
        return _fail(str(error))
    except (ccjax.TopologyError, ccjax.ObjParseError, ccjax.InputError, ValueError) as error:
        return _fail(f"{getattr(args, 'input', '')}: {error}")
    except NotImplementedError as error:
        return _fail(f"not supported: {error}")


if __name__ == "__main__":
    sys.exit(main())
