"""The `ccjax` command line: `subdivide`, `info` (and more subcommands as they land)."""

import argparse
import os
import sys

import numpy as np

__all__ = ["main"]


def _fail(message: str) -> int:
    print(f"ccjax: error: {message}", file=sys.stderr)
    return 2


def _load_cage(path: str, boundary: str | None = None):
    import ccjax

    if not os.path.exists(path) and path in ccjax._data.CAGES:
        return ccjax.bundled_cage(path) if boundary is None else ccjax.load_obj(ccjax._data.cage_path(path), boundary)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no such file: {path} (bundled cages: {', '.join(sorted(ccjax._data.CAGES))})")
    if not path.lower().endswith(".obj"):
        raise ValueError(f"{path}: control cages must be OBJ files (polygons and OpenSubdiv tags)")
    return ccjax.load_obj(path, boundary=boundary)


def cmd_subdivide(args) -> int:
    import ccjax

    mesh, positions = _load_cage(args.input, args.boundary)
    refined_mesh, refined = ccjax.subdivide(mesh, positions, args.levels)
    if args.limit:
        from ccjax import limit_operator

        refined = np.asarray(limit_operator(mesh, levels=args.levels).positions(positions))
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ccjax", description="Differentiable Catmull-Clark subdivision surfaces.")
    sub = parser.add_subparsers(dest="command", required=True)
    boundary = dict(choices=["edge_only", "edge_and_corner", "none"], default=None,
                    help="override the file's boundary interpolation")

    p = sub.add_parser("subdivide", help="refine a control cage (OBJ) and write the refined mesh (OBJ)")
    p.add_argument("input", help="an OBJ file, or the name of a bundled cage (spot)")
    p.add_argument("output")
    p.add_argument("--levels", type=int, default=2)
    p.add_argument("--limit", action="store_true", help="write limit positions of the refined vertices")
    p.add_argument("--boundary", **boundary)
    p.set_defaults(func=cmd_subdivide)

    p = sub.add_parser("info", help="describe a control cage: counts, valences, boundaries, tags, problems")
    p.add_argument("input")
    p.add_argument("--boundary", **boundary)
    p.set_defaults(func=cmd_info)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "levels", 0) is not None and getattr(args, "levels", 0) < 0:
        return _fail("--levels must be >= 0")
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
