"""OpenSubdiv reference oracle: Catmull-Clark subdivision through Blender (bpy).

Blender's Subdivision Surface modifier runs OpenSubdiv (Far/Osd) on the CPU.
This module drives it from Python so that tests can compare ccjax against an
independent, production implementation. It is meant to be imported from the
separate oracle virtualenv only (``.venv-oracle``, ``pip install bpy==5.0.1
numpy``); ``bpy`` is imported lazily inside the functions that need it, so
:func:`parse_obj` works without Blender.

Conventions (checked empirically with bpy 5.0.1 against hand computation and an
independent re-implementation of the OpenSubdiv rules):

* ``boundary="edge_only"``       -> ``boundary_smooth='ALL'``
  (OpenSubdiv ``VTX_BOUNDARY_EDGE_ONLY``);
  ``boundary="edge_and_corner"`` -> ``boundary_smooth='PRESERVE_CORNERS'``
  (``VTX_BOUNDARY_EDGE_AND_CORNER``: a boundary vertex with one face stays put).
* Creases are the float attributes ``crease_edge`` (EDGE domain) and
  ``crease_vert`` (POINT domain). Blender turns a crease value ``c`` in [0, 1]
  into the OpenSubdiv sharpness ``10 c^2``, so sharpness ``s`` is stored as
  ``c = sqrt(min(s, 10) / 10)`` (negative sharpness becomes 0).
* ``use_limit_surface=False`` returns the level-k refined control points
  (uniform refinement to ``levels``); ``use_limit_surface=True`` returns the
  limit positions of those points (adaptive evaluation, ``quality`` = 10).
* Blender works in float32: expect ~1e-7 relative agreement at best.
* Output vertex order is Blender's (coarse-vertex children first, then the
  interior points of each coarse edge, then the interior points of each face),
  not OpenSubdiv's level order: compare point *sets*.
* Vertices that no face uses are passed through unchanged (Blender keeps
  them out of the OpenSubdiv topology and copies them to the output).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

BOUNDARY_SMOOTH = {"edge_only": "ALL", "edge_and_corner": "PRESERVE_CORNERS"}
"""Map from OpenSubdiv vertex boundary interpolation to Blender's enum."""

SHARPNESS_INFINITE = 10.0
QUALITY = 10  # Blender's maximum adaptive isolation level (limit surface only)


# ---------------------------------------------------------------------------
# OBJ reading (self-contained, independent of ccjax)
# ---------------------------------------------------------------------------
def _parse_tag(words: list[str]):
    """Parse ``t name ni/nf/ns ints floats strings``; None if malformed."""
    if len(words) < 3:
        return None
    try:
        ni, nf, ns = (int(x) for x in words[2].split("/"))
    except ValueError:
        return None
    vals = words[3:]
    if len(vals) < ni + nf + ns:
        return None
    try:
        ints = [int(x) for x in vals[:ni]]
        floats = [float(x) for x in vals[ni:ni + nf]]
    except ValueError:
        return None
    strings = vals[ni + nf:ni + nf + ns]
    return (words[1], ints, floats, strings)


def parse_obj(path) -> dict:
    """Read an OBJ file: vertex positions, faces and OpenSubdiv ``t`` tags.

    Supports ``v``, ``f`` with ``v``, ``v/t``, ``v//n`` and ``v/t/n`` corners
    (1-based or negative indices), and OpenSubdiv tag lines
    ``t <name> <ni>/<nf>/<ns> <ints> <floats> <strings>`` (indices in tags are
    0-based and returned as written). Everything else is ignored.

    Returns ``dict(positions=(V,3) float64, faces=list[list[int]] 0-based,
    tags=list[(name, ints, floats, strings)])``.
    """
    positions: list[list[float]] = []
    faces: list[list[int]] = []
    tags = []
    for line in Path(path).read_text().splitlines():
        words = line.split()
        if not words:
            continue
        key = words[0]
        if key == "v":
            positions.append([float(x) for x in words[1:4]])
        elif key == "f":
            n = len(positions)
            face = []
            for w in words[1:]:
                i = int(w.split("/")[0])
                face.append(i - 1 if i > 0 else n + i)
            faces.append(face)
        elif key == "t" and line.startswith("t "):
            tag = _parse_tag(words)
            if tag is not None:
                tags.append(tag)
    return dict(positions=np.asarray(positions, dtype=np.float64).reshape(-1, 3),
                faces=faces, tags=tags)


def sharpness_to_crease(s) -> np.ndarray:
    """OpenSubdiv sharpness -> Blender crease value ``sqrt(clip(s,0,10)/10)``."""
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, SHARPNESS_INFINITE)
    return np.sqrt(s / SHARPNESS_INFINITE)


# ---------------------------------------------------------------------------
# Blender plumbing
# ---------------------------------------------------------------------------
def _bpy():
    import bpy  # noqa: PLC0415  (lazy: only the oracle venv has it)
    return bpy


def _reset():
    """Remove every object and mesh so calls do not accumulate data."""
    bpy = _bpy()
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj, do_unlink=True)
    for mesh in list(bpy.data.meshes):
        bpy.data.meshes.remove(mesh)


def _edge_face_counts(faces):
    """Unique undirected edges of a face list: (E,2) sorted pairs, face counts."""
    pairs = np.array([(f[i], f[(i + 1) % len(f)]) for f in faces for i in range(len(f))],
                     dtype=np.int64).reshape(-1, 2)
    pairs = np.sort(pairs, axis=1)
    return np.unique(pairs, axis=0, return_counts=True)


def drop_boundary_creases(faces, edge_creases):
    """Remove creases on boundary edges (one incident face).

    OpenSubdiv makes boundary edges infinitely sharp anyway, so this changes
    nothing there, but it keeps Blender's two-edge-vertex quirk (see
    :func:`blender_crease_deviations`) from turning boundary corners into
    sharp corners in ``edge_only`` mode.
    """
    if not edge_creases:
        return edge_creases
    edges, counts = _edge_face_counts(faces)
    boundary = {tuple(e) for e in edges[counts == 1].tolist()}
    return {k: v for k, v in edge_creases.items()
            if (min(k), max(k)) not in boundary}


def blender_crease_deviations(faces, edge_creases):
    """Vertices where Blender's creasing departs from OpenSubdiv's.

    Blender's OpenSubdiv converter adds ``min(s0, s1)`` to the sharpness of
    every vertex that has exactly two incident edges when both carry a
    user crease (``s0, s1 > 0``); OpenSubdiv itself applies the crease rule
    there. Call this after :func:`drop_boundary_creases`. Returns the sorted
    list of affected vertex indices (empty: Blender is faithful).
    """
    if not edge_creases:
        return []
    edges, _ = _edge_face_counts(faces)
    valence = np.bincount(edges.ravel())
    creased = {(min(k), max(k)) for k, s in edge_creases.items() if s > 0}
    n_creased = np.zeros_like(valence)
    for a, b in creased:
        n_creased[a] += 1
        n_creased[b] += 1
    return np.flatnonzero((valence == 2) & (n_creased == 2)).tolist()


def _build(positions, faces, edge_creases, vertex_creases):
    """Create a mesh object from positions/faces with crease attributes."""
    bpy = _bpy()
    _reset()
    positions = np.asarray(positions, dtype=np.float64)
    edge_creases = drop_boundary_creases(faces, edge_creases)
    mesh = bpy.data.meshes.new("cage")
    mesh.from_pydata(positions.tolist(), [], [list(map(int, f)) for f in faces])
    mesh.update()
    if edge_creases:
        ev = np.empty(2 * len(mesh.edges), dtype=np.int64)
        mesh.edges.foreach_get("vertices", ev)
        ev = np.sort(ev.reshape(-1, 2), axis=1)
        n_v = len(positions)
        key = ev[:, 0] * n_v + ev[:, 1]
        order = np.argsort(key)
        pairs = np.sort(np.asarray(list(edge_creases.keys()), dtype=np.int64), axis=1)
        qkey = pairs[:, 0] * n_v + pairs[:, 1]
        pos = np.searchsorted(key[order], qkey)
        pos = np.minimum(pos, len(key) - 1)
        found = key[order][pos] == qkey
        if not found.all():
            raise KeyError(f"crease edges not in mesh: {pairs[~found].tolist()}")
        crease = np.zeros(len(key), dtype=np.float32)
        crease[order[pos]] = sharpness_to_crease(list(edge_creases.values()))
        attr = mesh.attributes.new("crease_edge", "FLOAT", "EDGE")
        attr.data.foreach_set("value", crease)
    if vertex_creases:
        crease = np.zeros(len(positions), dtype=np.float32)
        idx = np.asarray(list(vertex_creases.keys()), dtype=np.int64)
        crease[idx] = sharpness_to_crease(list(vertex_creases.values()))
        attr = mesh.attributes.new("crease_vert", "FLOAT", "POINT")
        attr.data.foreach_set("value", crease)
    obj = bpy.data.objects.new("cage", mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _add_subsurf(obj, levels, boundary, limit):
    if boundary not in BOUNDARY_SMOOTH:
        raise ValueError(f"boundary must be one of {sorted(BOUNDARY_SMOOTH)}")
    mod = obj.modifiers.new("subsurf", "SUBSURF")
    mod.subdivision_type = "CATMULL_CLARK"
    mod.levels = levels
    mod.render_levels = levels
    mod.quality = QUALITY
    mod.use_limit_surface = bool(limit)
    mod.uv_smooth = "NONE"
    mod.boundary_smooth = BOUNDARY_SMOOTH[boundary]
    mod.use_creases = True
    mod.use_custom_normals = False
    return mod


def _evaluate(obj, with_faces=True):
    """Evaluate the modifier stack; return (points float64 (N,3), faces)."""
    bpy = _bpy()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    depsgraph.update()
    ev = obj.evaluated_get(depsgraph)
    me = ev.to_mesh()
    try:
        co = np.empty(3 * len(me.vertices), dtype=np.float32)
        me.vertices.foreach_get("co", co)
        faces = None
        if with_faces:
            n_poly = len(me.polygons)
            start = np.empty(n_poly, dtype=np.int64)
            total = np.empty(n_poly, dtype=np.int64)
            me.polygons.foreach_get("loop_start", start)
            me.polygons.foreach_get("loop_total", total)
            corner = np.empty(len(me.loops), dtype=np.int64)
            me.loops.foreach_get("vertex_index", corner)
            faces = [corner[s:s + t].tolist() for s, t in zip(start, total)]
    finally:
        ev.to_mesh_clear()
    return co.reshape(-1, 3).astype(np.float64), faces


def _set_positions(obj, positions):
    mesh = obj.data
    mesh.vertices.foreach_set("co", np.asarray(positions, dtype=np.float32).ravel())
    mesh.update()


# ---------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------
def blender_subdivide(positions, faces, levels, *, boundary="edge_only",
                      edge_creases=None, vertex_creases=None, limit=False,
                      time_update=True) -> dict:
    """Subdivide a polygon cage with Blender's (OpenSubdiv) Catmull-Clark.

    Args:
        positions: (V, 3) control point positions.
        faces: list of faces, each a list of 0-based vertex indices.
        levels: number of uniform refinement levels (1..11).
        boundary: ``"edge_only"`` or ``"edge_and_corner"``.
        edge_creases: optional ``{(a, b): sharpness}`` (OpenSubdiv sharpness,
            >= 10 is infinitely sharp); every pair must be an edge of a face.
            Creases on boundary edges are dropped (they are infinitely sharp
            anyway). Check :func:`blender_crease_deviations` for the one case
            Blender cannot reproduce.
        vertex_creases: optional ``{v: sharpness}``.
        limit: if True, return limit-surface positions of the level-k points
            (``use_limit_surface``), else the level-k refined control points.
        time_update: also time a second evaluation after changing only the
            vertex positions (the positions are scaled by 1.01 and restored).

    Returns:
        ``dict(points=(N,3) float64, faces=list[list[int]],
        seconds_first=float, seconds_update=float)`` in Blender's vertex
        order. ``seconds_update`` is NaN when ``time_update`` is False.
    """
    positions = np.asarray(positions, dtype=np.float64)
    obj = _build(positions, faces, edge_creases, vertex_creases)
    _add_subsurf(obj, levels, boundary, limit)
    t0 = time.perf_counter()
    points, out_faces = _evaluate(obj)
    seconds_first = time.perf_counter() - t0
    seconds_update = float("nan")
    if time_update:
        _set_positions(obj, positions * 1.01)
        t0 = time.perf_counter()
        moved, _ = _evaluate(obj, with_faces=False)
        seconds_update = time.perf_counter() - t0
        if moved.shape != points.shape or not np.allclose(
                moved, points * 1.01, rtol=1e-5, atol=1e-5 * (np.abs(points).max() + 1)):
            raise RuntimeError("Blender did not re-evaluate after a position update")
    _reset()
    return dict(points=points, faces=out_faces,
                seconds_first=seconds_first, seconds_update=seconds_update)


def blender_benchmark(positions, faces, levels, *, boundary="edge_only", repeats=3):
    """Time Blender's subdivision of a cage.

    Returns ``(seconds_first_eval, seconds_update_eval, n_output_vertices)``:
    the first evaluation (topology analysis + refinement) and the best of
    ``repeats`` re-evaluations after changing only the vertex positions
    (Blender then reuses its cached OpenSubdiv topology).
    """
    positions = np.asarray(positions, dtype=np.float64)
    obj = _build(positions, faces, None, None)
    _add_subsurf(obj, levels, boundary, False)
    t0 = time.perf_counter()
    points, _ = _evaluate(obj, with_faces=False)
    first = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    best = float("inf")
    for _ in range(max(1, repeats)):
        _set_positions(obj, positions + 1e-3 * rng.standard_normal(positions.shape))
        t0 = time.perf_counter()
        _evaluate(obj, with_faces=False)
        best = min(best, time.perf_counter() - t0)
    _reset()
    return first, best, len(points)


def tags_to_creases(tags, n_vertices=None):
    """Turn OpenSubdiv ``crease``/``corner`` tags into crease dictionaries.

    A tag gives either one sharpness for all its edges/vertices or one per
    item; negative sharpness becomes 0. Later tags override earlier ones.
    Returns ``(edge_creases {(a,b): s}, vertex_creases {v: s})``.
    """
    edges: dict[tuple[int, int], float] = {}
    verts: dict[int, float] = {}
    for name, ints, floats, _ in tags:
        if name == "crease":
            pairs = list(zip(ints[0::2], ints[1::2]))
            vals = floats if len(floats) == len(pairs) else floats[:1] * len(pairs)
            for (a, b), s in zip(pairs, vals):
                edges[(min(a, b), max(a, b))] = max(float(s), 0.0)
        elif name == "corner":
            vals = floats if len(floats) == len(ints) else floats[:1] * len(ints)
            for v, s in zip(ints, vals):
                verts[int(v)] = max(float(s), 0.0)
    return edges, verts
