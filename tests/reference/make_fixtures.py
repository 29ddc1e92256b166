"""Generate OpenSubdiv reference fixtures with Blender (bpy 5.0.1).

Run from the repository root with the oracle virtualenv::

    .venv-oracle/bin/python tests/reference/make_fixtures.py [--data DIR] [--out DIR]

``DIR`` defaults to ``<repo>/../shared/data`` (the OpenSubdiv shapes in
``opensubdiv/catmark_*.obj`` and Keenan Crane's cages in ``crane/``). Writes
``tests/reference/fixtures/<shape>__<boundary>__L<level>[__limit].npz``,
``index.json`` and ``SKIPPED.md`` (shapes Blender cannot reproduce faithfully,
with the reason). A shape from the tag-free list evaluated a second time
with its ``crease``/``corner`` tags gets the suffix ``__creased``.

Each ``.npz`` holds ``points`` (float64 (n,3): all refined vertices in
Blender's order, or a sorted ``default_rng(0)`` subset of ``MAX_POINTS`` when
there are more), ``n_points``, ``n_faces``, ``level``, ``boundary``,
``shape``, ``bpy_version``, ``creases_applied`` and ``limit``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import oracle  # noqa: E402

MAX_POINTS = 6000
LEVELS = (1, 2, 3)
BOUNDARIES = ("edge_only", "edge_and_corner")

# Shapes evaluated without crease/corner tags, in both boundary modes.
TAG_FREE = [
    "cube", "pyramid", "torus", "tent", "flap", "flap2", "fan", "quadstrips",
    "nonquads", "edgeonly", "edgecorner", "gregory_test0", "gregory_test1",
    "gregory_test2", "gregory_test5", "gregory_test8", "pole8", "pole64",
    "xord_interior", "xord_boundary", "toroidal_tet", "val2_interior",
    "smoothtris0", "lefthanded", "righthanded", "nonman_bareverts",
]
LIMIT_SHAPES = ["cube", "torus", "pole8", "gregory_test2", "tent", "nonquads"]
LIMIT_LEVEL = 2
CRANE = {  # name: (relative path, levels)
    "spot": ("crane/spot/spot_control_mesh.obj", (1, 2)),
    "blub": ("crane/blub/blub_control_mesh.obj", (1, 2, 3)),
    "bob": ("crane/bob/bob_controlmesh.obj", (1, 2)),
}
INTERPOLATE_BOUNDARY = {1: "edge_and_corner", 2: "edge_only"}
NOTES = """Notes:

- Variant `tag-free` is the shape with its crease/corner tags ignored, evaluated
  in both boundary modes; `with tags` is the shape with its own tags.
- Repeated-vertex faces, observed with bpy 5.0.1: at level 1, nonman_quadpole8
  gives 66 vertices in Blender against 73 from OpenSubdiv's topology rules
  (17 + 40 edges + 16 faces; 8 of the 40 edges are degenerate), nonman_edges
  447 against 464.
- Creases on boundary edges are dropped before they reach Blender: OpenSubdiv
  makes boundary edges infinitely sharp anyway, and this keeps Blender's
  two-edge-vertex rule from sharpening boundary corners.
- Non-manifold shapes that are kept (fan, nonman_edge100, nonman_verts,
  val2_nonman, gregory_test4, nonman_bareverts, ...) were checked against an
  independent re-implementation of OpenSubdiv's rules (non-manifold edges and
  vertices made infinitely sharp): they agree to float32 precision. Vertices
  that no face uses are copied through unchanged, as in OpenSubdiv.
"""


def unsupported_tags(tags) -> list[str]:
    """Reasons why Blender cannot express a shape's tags (empty: it can)."""
    reasons = []
    for name, ints, _, strings in tags:
        if name == "hole":
            reasons.append("`t hole`: Blender has no face holes")
        elif name == "creasemethod" and strings and strings[0] == "chaikin":
            reasons.append("`t creasemethod chaikin`: Blender always uses the uniform crease rule")
        elif name == "smoothtriangles" and strings and strings[0] == "smooth":
            reasons.append("`t smoothtriangles smooth`: Blender always uses the Catmark triangle rule")
        elif name == "interpolateboundary" and ints and ints[0] == 0:
            reasons.append("`t interpolateboundary 0` (none): Blender offers only edge-only and edge-and-corner")
        elif name in ("vertexedit", "edgeedit", "faceedit"):
            reasons.append(f"`t {name}`: hierarchical edits (Hbr only) are not expressible in Blender")
    return sorted(set(reasons))


def topology_problems(faces) -> list[str]:
    """Topology Blender's mesh cannot carry to OpenSubdiv unchanged."""
    bad = [i for i, f in enumerate(faces) if len(set(f)) != len(f)]
    if bad:
        return [f"{len(bad)} face(s) with a repeated vertex: OpenSubdiv makes a separate "
                "edge instance for each degenerate or repeated face edge, Blender's mesh "
                "has one edge per vertex pair, so the refined vertex counts differ"]
    return []


def file_boundary(tags) -> str | None:
    """The shape's ``interpolateboundary`` as a boundary mode (None for 0)."""
    value = 2
    for name, ints, _, _ in tags:
        if name == "interpolateboundary" and ints:
            value = ints[0]
    return INTERPOLATE_BOUNDARY.get(value)


def has_boundary(faces) -> bool:
    _, counts = oracle._edge_face_counts(faces)
    return bool((counts == 1).any())


class Writer:
    """Writes fixtures and collects the index and the skip list."""

    def __init__(self, out: Path):
        self.out = out
        self.out.mkdir(parents=True, exist_ok=True)
        for old in self.out.glob("*.npz"):
            old.unlink()
        self.index: list[dict] = []
        self.skipped: list[tuple[str, str, str]] = []
        self.done: set[str] = set()
        import bpy  # noqa: PLC0415
        self.bpy_version = bpy.app.version_string

    def skip(self, shape, variant, reason):
        print(f"SKIP {shape} [{variant}]: {reason}", flush=True)
        self.skipped.append((shape, variant, reason))

    def make(self, shape, mesh, level, boundary, *, edge_creases=None,
             vertex_creases=None, limit=False, suffix="") -> bool:
        stem = f"{shape}__{boundary}__L{level}{'__limit' if limit else ''}{suffix}"
        if stem in self.done:
            return True
        try:
            res = oracle.blender_subdivide(
                mesh["positions"], mesh["faces"], level, boundary=boundary,
                edge_creases=edge_creases, vertex_creases=vertex_creases,
                limit=limit, time_update=False)
        except Exception as exc:  # record, do not drop silently
            self.skip(shape, stem, f"Blender failed: {exc!r}")
            return False
        points = res["points"]
        n_points = len(points)
        if n_points > MAX_POINTS:
            idx = np.sort(np.random.default_rng(0).choice(n_points, MAX_POINTS, replace=False))
            points = points[idx]
        meta = dict(shape=shape, boundary=boundary, level=level, limit=bool(limit),
                    n_points=n_points, n_faces=len(res["faces"]),
                    creases_applied=bool(edge_creases or vertex_creases))
        np.savez_compressed(self.out / f"{stem}.npz", points=points.astype(np.float64),
                            bpy_version=np.array(self.bpy_version),
                            **{k: np.array(v) for k, v in meta.items()})
        self.index.append(dict(file=f"{stem}.npz", n_stored=len(points), **meta))
        self.done.add(stem)
        print(f"wrote {stem}: {n_points} points, {meta['n_faces']} faces "
              f"({res['seconds_first'] * 1e3:.1f} ms)", flush=True)
        return True

    def finish(self):
        self.index.sort(key=lambda r: r["file"])
        (self.out / "index.json").write_text(json.dumps(
            dict(bpy_version=self.bpy_version, max_points=MAX_POINTS, fixtures=self.index),
            indent=1) + "\n")
        lines = ["# Shapes not generated as fixtures", "",
                 f"Written by `tests/reference/make_fixtures.py` (bpy {self.bpy_version}). "
                 "Each row is an OpenSubdiv regression shape (or a variant of it) that "
                 "Blender's Subdivision Surface modifier cannot reproduce faithfully.", "",
                 "| shape | variant | reason |", "| --- | --- | --- |"]
        lines += [f"| {s} | {v} | {r} |" for s, v, r in self.skipped]
        lines += ["", NOTES]
        (self.out / "SKIPPED.md").write_text("\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=HERE.parents[1].parent / "shared" / "data")
    ap.add_argument("--out", type=Path, default=HERE / "fixtures")
    args = ap.parse_args(argv)
    osd = args.data / "opensubdiv"
    w = Writer(args.out)

    def load(name):
        return oracle.parse_obj(osd / f"catmark_{name}.obj")

    # 1. Tag-free shapes (crease/corner tags ignored), both boundary modes.
    for name in TAG_FREE:
        mesh = load(name)
        problems = topology_problems(mesh["faces"])
        if problems:
            w.skip(name, "tag-free", "; ".join(problems))
            continue
        for boundary in BOUNDARIES:
            for level in LEVELS:
                w.make(name, mesh, level, boundary)

    # 2. Every shape with its own crease/corner/boundary tags.
    creased_shapes = []
    for path in sorted(osd.glob("catmark_*.obj")):
        name = path.stem.removeprefix("catmark_")
        mesh = oracle.parse_obj(path)
        tags = mesh["tags"]
        reasons = unsupported_tags(tags) + topology_problems(mesh["faces"])
        edge_creases, vertex_creases = oracle.tags_to_creases(tags)
        creased = bool(edge_creases or vertex_creases)
        boundary = file_boundary(tags)
        if not reasons and creased:
            dev = oracle.blender_crease_deviations(
                mesh["faces"], oracle.drop_boundary_creases(mesh["faces"], edge_creases))
            if dev:
                reasons.append(
                    f"vertices {dev} have exactly two edges, both creased: Blender adds the "
                    "smaller edge sharpness to the vertex sharpness (a corner), OpenSubdiv "
                    "applies the crease rule")
        if reasons:
            w.skip(name, "with tags", "; ".join(reasons))
            continue
        suffix = "__creased" if (creased and name in TAG_FREE) else ""
        if creased:
            creased_shapes.append((name, mesh, boundary, edge_creases, vertex_creases, suffix))
        for level in LEVELS:
            w.make(name, mesh, level, boundary, edge_creases=edge_creases,
                   vertex_creases=vertex_creases, suffix=suffix)

    # 3. Limit surface at level 2 (both modes where the shape has a boundary).
    for name in LIMIT_SHAPES:
        mesh = load(name)
        for boundary in BOUNDARIES if has_boundary(mesh["faces"]) else BOUNDARIES[:1]:
            w.make(name, mesh, LIMIT_LEVEL, boundary, limit=True)

    # 3b. Limit surface at level 2 of every creased shape Blender expresses, with its tags.
    for name, mesh, boundary, edge_creases, vertex_creases, suffix in creased_shapes:
        w.make(name, mesh, LIMIT_LEVEL, boundary, edge_creases=edge_creases,
               vertex_creases=vertex_creases, limit=True, suffix=suffix)

    # 4. Keenan Crane's control cages (closed), edge-only.
    for name, (rel, levels) in CRANE.items():
        mesh = oracle.parse_obj(args.data / rel)
        for level in levels:
            w.make(name, mesh, level, "edge_only")
        if name == "spot":
            w.make(name, mesh, LIMIT_LEVEL, "edge_only", limit=True)

    w.finish()
    total = sum(p.stat().st_size for p in args.out.iterdir())
    print(f"{len(w.index)} fixtures, {len(w.skipped)} skipped, {total / 1e6:.2f} MB in {args.out}")


if __name__ == "__main__":
    main()
