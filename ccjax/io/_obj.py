"""OBJ files with polygons and OpenSubdiv's `t` tag lines (crease, corner, hole, interpolateboundary, ...).

Tag grammar (OpenSubdiv's `regression/common/shape_utils.cpp`): `t <name> <ni>/<nf>/<ns> <ni ints> <nf floats>
<ns strings>`, indices 0-based. `crease` takes vertex pairs and one sharpness for all or one per pair;
`corner` vertices and one or per-vertex sharpness; `hole` face indices; `interpolateboundary` 0 (none),
1 (edge and corner) or 2 (edge only); `creasemethod` `normal` or `chaikin`; `smoothtriangles` `catmark`
or `smooth`. Hierarchical edits (`vertexedit`, `edgeedit`, `faceedit`) are ignored, as OpenSubdiv 3 does,
with a warning; face-varying tags are ignored (ccjax interpolates no face-varying data).
"""

import os
import warnings

import numpy as np
from jaxtyping import Float

from .._errors import InputError, TopologyError, TopologyErrorCode, list_some
from .._inputs import check_positions
from .._topology.mesh import Mesh

__all__ = ["load_obj", "save_obj", "ObjParseError"]

_BOUNDARY_FROM_TAG = {0: "none", 1: "edge_and_corner", 2: "edge_only"}
_TAG_FROM_BOUNDARY = {v: k for k, v in _BOUNDARY_FROM_TAG.items()}
_CREASE_METHODS = {"normal": "uniform", "uniform": "uniform", "chaikin": "chaikin"}
_IGNORED_TAGS = {"vertexedit", "edgeedit", "faceedit"}
_FACE_VARYING_TAGS = {"facevaryinginterpolateboundary", "facevaryingpropagatecorners"}
_SKIPPED_RECORDS = {"vt", "vn", "vp", "s", "g", "o", "mtllib", "usemtl", "l", "p", "cstype", "deg"}


class ObjParseError(ValueError):
    """A malformed OBJ line; the message gives the file, the line number and the line."""


def load_obj(path: str | os.PathLike, boundary: str | None = None) -> tuple[Mesh, Float[np.ndarray, "n_vertices 3"]]:
    """Reads an OBJ file with polygon faces and OpenSubdiv tags.

    **Arguments:**

    - `path`: the file.
    - `boundary`: overrides the file's `interpolateboundary` tag: `"edge_only"`, `"edge_and_corner"` or
      `"none"`. Without tag or override, `"edge_only"` (OpenSubdiv's default).

    **Returns:** `(mesh, positions)` with positions `(n_vertices, 3)` float64.

    Raises `ObjParseError` with the line number for malformed lines or face indices out of range,
    `TopologyError` for meshes ccjax cannot subdivide, `InputError` for NaN/Inf coordinates.
    """
    path = os.fspath(path)
    with open(path, encoding="utf-8-sig", errors="replace") as handle:  # "-sig": a byte-order mark is skipped
        text = handle.read()
    reader = _ObjReader(path)
    for number, line in enumerate(text.splitlines(), start=1):
        reader.read_line(number, line)
    return reader.build(boundary)


class _ObjReader:
    def __init__(self, path: str):
        self.path = path
        self.positions: list[list[float]] = []
        self.faces: list[list[int]] = []
        self.tags: dict = {"crease": [], "corner": [], "hole": []}
        self.tag_lines: list[int] = []
        self.options: dict = {}

    def fail(self, number: int, line: str, why: str):
        raise ObjParseError(f"{self.path}:{number}: {why}: {line.strip()!r}")

    def read_line(self, number: int, line: str) -> None:
        words = line.partition("#")[0].split()  # a comment runs to the end of the line
        if not words:
            return
        kind = words[0]
        if kind == "v":
            try:
                xyz = [float(w) for w in words[1:4]]
            except ValueError:
                self.fail(number, line, "vertex coordinates must be numbers")
            if len(xyz) != 3:
                self.fail(number, line, "a vertex needs 3 coordinates")
            self.positions.append(xyz)
        elif kind == "f":
            self.faces.append(self._face(number, line, words[1:]))
        elif kind == "t":
            self._tag(number, line, words[1:])
        elif kind not in _SKIPPED_RECORDS:
            self.fail(number, line, f"unknown OBJ record {kind!r}")

    def _face(self, number: int, line: str, words: list[str]) -> list[int]:
        if len(words) < 3:
            self.fail(number, line, f"a face needs at least 3 vertices, got {len(words)}")
        n = len(self.positions)
        indices = []
        for word in words:
            try:
                index = int(word.split("/")[0])
            except ValueError:
                self.fail(number, line, f"bad face vertex {word!r}")
            if index == 0 or index > n or index < -n:
                self.fail(number, line, f"face vertex index {index} out of range (the file has {n} vertices so far)")
            indices.append(index - 1 if index > 0 else n + index)
        return indices

    def _tag(self, number: int, line: str, words: list[str]) -> None:
        if len(words) < 2:
            self.fail(number, line, "a tag needs a name and counts 'ni/nf/ns'")
        name, counts = words[0], words[1].split("/")
        if len(counts) != 3 or not all(c.isascii() and c.isdigit() for c in counts):
            self.fail(number, line, "tag counts must be three non-negative integers 'ni/nf/ns'")
        ni, nf, ns = (int(c) for c in counts)
        values = words[2:]
        if len(values) < ni + nf + ns:
            self.fail(number, line, f"tag declares {ni} ints, {nf} floats and {ns} strings but has {len(values)} values")
        try:
            ints = [int(w) for w in values[:ni]]
            floats = [float(w) for w in values[ni : ni + nf]]
        except ValueError:
            self.fail(number, line, "tag values do not match the declared ints and floats")
        if any(not -(2**63) <= i < 2**63 for i in ints):
            self.fail(number, line, "tag integers must fit in 64 bits")
        if name in ("crease", "corner", "hole"):
            self.tag_lines.append(number)
        strings = values[ni + nf : ni + nf + ns]
        if name == "crease":
            if ni % 2 or nf not in (1, ni // 2):
                self.fail(number, line, "crease needs vertex pairs and one sharpness or one per pair")
            self.tags["crease"].append((np.reshape(ints, (-1, 2)), np.broadcast_to(floats, (ni // 2,))))
        elif name == "corner":
            if nf not in (1, ni):
                self.fail(number, line, "corner needs vertices and one sharpness or one per vertex")
            self.tags["corner"].append((np.asarray(ints), np.broadcast_to(floats, (ni,))))
        elif name == "hole":
            self.tags["hole"].extend(ints)
        elif name == "interpolateboundary":
            if ni != 1 or ints[0] not in _BOUNDARY_FROM_TAG:
                self.fail(number, line, "interpolateboundary takes one int: 0, 1 or 2")
            self.options["boundary"] = _BOUNDARY_FROM_TAG[ints[0]]
        elif name == "creasemethod":
            if ns != 1 or strings[0] not in _CREASE_METHODS:
                self.fail(number, line, "creasemethod takes one string: normal or chaikin")
            self.options["crease_method"] = _CREASE_METHODS[strings[0]]
        elif name == "smoothtriangles":
            if ns != 1 or strings[0] not in ("catmark", "smooth"):
                self.fail(number, line, "smoothtriangles takes one string: catmark or smooth")
            self.options["triangle_rule"] = strings[0]
        elif name in _IGNORED_TAGS:
            warnings.warn(f"{self.path}:{number}: hierarchical edit tag {name!r} ignored (as OpenSubdiv 3 does)")
        elif name not in _FACE_VARYING_TAGS:
            self.fail(number, line, f"unknown tag {name!r}")

    def build(self, boundary: str | None) -> tuple[Mesh, np.ndarray]:
        positions = np.asarray(self.positions, dtype=np.float64).reshape(-1, 3)
        bad = np.flatnonzero(~np.isfinite(positions).all(axis=1))
        if bad.size:
            raise InputError(f"{self.path}: NaN or Inf coordinates at vertices {bad[:10].tolist()}")
        options = dict(self.options)
        if boundary is not None:
            options["boundary"] = boundary
        crease = self.tags["crease"]
        corner = self.tags["corner"]
        try:
            mesh = self._mesh(len(positions), crease, corner, options)
        except TopologyError as error:
            if error.code is TopologyErrorCode.BAD_TAG and self.tag_lines:
                raise TopologyError(error.code, error.indices, f"{self.path} (tags on lines "
                                    f"{list_some(self.tag_lines)}): " + str(error).split(": ", 2)[-1]) from None
            raise
        return mesh, positions

    def _mesh(self, n_vertices, crease, corner, options) -> Mesh:
        return Mesh(
            self.faces,
            n_vertices,
            edge_sharpness=(np.concatenate([c[0] for c in crease]), np.concatenate([c[1] for c in crease]))
            if crease
            else None,
            vertex_sharpness=(np.concatenate([c[0] for c in corner]), np.concatenate([c[1] for c in corner]))
            if corner
            else None,
            holes=np.asarray(self.tags["hole"], dtype=np.int64) if self.tags["hole"] else None,
            **options,
        )


def save_obj(path: str | os.PathLike, mesh: Mesh, positions: Float[np.ndarray, "n_vertices 3"]) -> None:
    """Writes `mesh` with `positions (n_vertices, 3)` as OBJ polygons plus OpenSubdiv tags.

    Tags are written only where they differ from the defaults (edge-only boundary, uniform creases,
    Catmark triangles), so `load_obj(save_obj(...))` round-trips topology, tags and positions. Raises
    `InputError` for positions of another shape, not real numbers, or with NaN/Inf (nothing is written).
    """
    points = check_positions(mesh, positions)
    if points.shape[1] != 3:
        raise InputError(f"positions must have shape ({mesh.n_vertices}, 3), got {points.shape}")
    lines = ["# written by ccjax"]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in points.tolist()]
    one_based = (mesh.face_verts + 1).astype(str)
    lines += ["f " + " ".join(face) for face in np.split(one_based, mesh.face_offsets[1:-1])]
    sharp = np.flatnonzero(mesh.edge_sharpness)
    if sharp.size:
        pairs = " ".join(map(str, mesh.edges[sharp].ravel().tolist()))
        values = " ".join(f"{s:.9g}" for s in mesh.edge_sharpness[sharp])
        lines.append(f"t crease {2 * sharp.size}/{sharp.size}/0 {pairs} {values}")
    corners = np.flatnonzero(mesh.vertex_sharpness)
    if corners.size:
        values = " ".join(f"{s:.9g}" for s in mesh.vertex_sharpness[corners])
        lines.append(f"t corner {corners.size}/{corners.size}/0 {' '.join(map(str, corners.tolist()))} {values}")
    holes = np.flatnonzero(mesh.holes)
    if holes.size:
        lines.append(f"t hole {holes.size}/0/0 {' '.join(map(str, holes.tolist()))}")
    if mesh.boundary != "edge_only":
        lines.append(f"t interpolateboundary 1/0/0 {_TAG_FROM_BOUNDARY[mesh.boundary]}")
    if mesh.crease_method == "chaikin":
        lines.append("t creasemethod 0/0/1 chaikin")
    if mesh.triangle_rule == "smooth":
        lines.append("t smoothtriangles 0/0/1 smooth")
    with open(os.fspath(path), "w", encoding="utf-8") as handle:
        handle.write("\n".join(lines) + "\n")
