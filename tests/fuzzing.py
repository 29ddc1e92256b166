"""Seeded fuzzing of ccjax's public entry points: mutated OBJ files and random arguments.

A *case* is a function `case(rng, tmp)` that builds random input with a numpy `Generator`, calls ccjax, and
checks what comes back (`expect`: finite, the right shape, rows summing to 1, round trips, a reference
computation). `run_cases` runs cases and sorts each outcome into *ok* (a valid result), *error* (a documented
ccjax error: `TopologyError`, `InputError`, `ObjParseError`; no `NotImplementedError` is left for input
`refine` accepts) or *escape* (any other exception, a failed check, a numpy warning such as an overflow or a
discarded imaginary part, or a case running past its time limit). Case `i` of seed `s` draws from
`default_rng([s, i])`, so any escape replays alone (`benchmarks/fuzz.py --seed s --case i`).

`tests/test_fuzz.py` runs a few thousand cases in the default suite; `benchmarks/fuzz.py` runs longer campaigns.
"""

import contextlib
import dataclasses
import functools
import os
import pathlib
import signal
import tempfile
import time
import traceback
import warnings

import numpy as np
import scipy.sparse as sp

import ccjax
import ccjax._topology.mesh
from ccjax import InputError, Mesh, ObjParseError, TopologyError

DATA = pathlib.Path(__file__).parent / "data"

# Small OpenSubdiv shapes (and Crane's Spot) whose mutations the OBJ cases read: every kind of tag, boundary,
# hole, non-quad and non-manifold file, each small enough to refine in a millisecond.
BASE_SHAPES = (
    "catmark_pyramid", "catmark_pyramid_creases1", "catmark_cube", "catmark_cube_corner3", "catmark_cube_creases1",
    "catmark_hole_test1", "catmark_hole_test4", "catmark_flap", "catmark_gregory_test4", "catmark_tent_creases1",
    "catmark_square_hedit0", "catmark_fvar_bound3", "catmark_pole8", "catmark_val2_back2back", "catmark_fan",
    "catmark_chaikin1", "catmark_dart_edgecorner", "catmark_toroidal_tet", "catmark_torus_creases1",
    "catmark_nonquads", "catmark_smoothtris1", "catmark_nonman_verts", "catmark_nonman_bareverts",
    "catmark_edgenone", "catmark_xord_boundary", "catmark_val2_interior", "spot_control_mesh",
)

ERRORS = (TopologyError, InputError, ObjParseError)  # (no NotImplementedError is left for valid cages)
"""What a case may raise: ccjax's documented errors (`FitError` is added once the fitting layer is imported)."""


class Failed(AssertionError):
    """A result that came back but is wrong (NaN, a bad shape, a broken invariant)."""


class KnownOpen(Exception):
    """Input that hits a known, open problem outside this branch's modules (each has a strict-xfail regression
    test in `tests/test_fuzz.py`); counted apart from escapes until it is fixed."""


class CaseTimeout(BaseException):
    """A case ran past its time limit (a hang or a runaway allocation)."""


def pick(rng, options):
    """One element of the list `options` (of any objects; `rng.choice` would turn them into an array)."""
    return options[int(rng.integers(0, len(options)))]


def expect(condition, message: str) -> None:
    """Raises `Failed(message)` unless `condition`."""
    if not condition:
        raise Failed(message)


KINDS = ("ok", "error", "known", "escape")


@dataclasses.dataclass
class Outcome:
    """One case: its name and index, `kind` (one of `KINDS`), a one-line detail and its time."""

    name: str
    index: int
    kind: str
    detail: str = ""
    seconds: float = 0.0


@dataclasses.dataclass
class Report:
    """The outcomes of a run and its figures."""

    seed: int
    outcomes: list
    seconds: float

    @property
    def escapes(self) -> list:
        return [o for o in self.outcomes if o.kind == "escape"]

    def counts(self) -> dict:
        """`{case name: (ok, error, known, escape)}`."""
        table: dict = {}
        for o in self.outcomes:
            row = table.setdefault(o.name, [0, 0, 0, 0])
            row[KINDS.index(o.kind)] += 1
        return {name: tuple(row) for name, row in sorted(table.items())}

    def summary(self) -> str:
        kinds = [o.kind for o in self.outcomes]
        lines = [f"seed {self.seed}: {len(kinds)} cases in {self.seconds:.1f} s: {kinds.count('ok')} valid results, "
                 f"{kinds.count('error')} ccjax errors, {kinds.count('escape')} escapes, {kinds.count('known')} "
                 "known open (strict xfail tests)"]
        for detail in sorted({o.detail for o in self.outcomes if o.kind == "known"}):
            lines.append(f"  known open: {detail}")
        for o in self.escapes[:20]:
            lines.append(f"  ESCAPE {o.name} case {o.index}: {o.detail}")
        return "\n".join(lines)


@contextlib.contextmanager
def _time_limit(seconds: float):
    if seconds is None or not hasattr(signal, "setitimer"):
        yield
        return

    def alarm(signum, frame):
        raise CaseTimeout(f"ran past {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


_WATCHED_WARNINGS = (RuntimeWarning, np.exceptions.ComplexWarning)


def run_case(name: str, case, seed: int, index: int, tmp: pathlib.Path, *, time_limit: float | None = 60.0,
             errors: tuple = ERRORS) -> Outcome:
    """Runs one case with `default_rng([seed, index])` and classifies what happened."""
    rng = np.random.default_rng([seed, index])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            with _time_limit(time_limit):
                case(rng, tmp)
        except errors as error:
            return _with_warnings(Outcome(name, index, "error", f"{type(error).__name__}: {error}"[:300]), caught)
        except Failed as failure:
            return Outcome(name, index, "escape", f"wrong result: {failure}"[:500])
        except KnownOpen as known:
            return Outcome(name, index, "known", str(known)[:300])
        except CaseTimeout as error:
            return Outcome(name, index, "escape", f"hang: {error}")
        except Exception as error:  # noqa: BLE001 - anything else is what the fuzzing looks for
            where = traceback.extract_tb(error.__traceback__)[-1]
            detail = f"{type(error).__name__}: {error} (at {os.path.basename(where.filename)}:{where.lineno})"
            return Outcome(name, index, "escape", detail[:500])
    return _with_warnings(Outcome(name, index, "ok"), caught)


def _with_warnings(outcome: Outcome, caught) -> Outcome:
    watched = [w for w in caught if issubclass(w.category, _WATCHED_WARNINGS)]
    if watched:
        w = watched[0]
        return Outcome(outcome.name, outcome.index, "escape",
                       f"{w.category.__name__}: {w.message} (at {os.path.basename(w.filename)}:{w.lineno})")
    return outcome


def run_cases(cases: dict, n_cases: int, seed: int, *, weights: dict | None = None, time_limit: float | None = 60.0,
              errors: tuple = ERRORS, only: int | None = None) -> Report:
    """Runs `n_cases` cases drawn from `cases` (`{name: case}`, chosen with `weights`) with seed `seed`.

    Case `i` is chosen and run with `default_rng([seed, i])` (`only=i` runs that case alone).
    """
    names = sorted(cases)
    p = np.asarray([(weights or {}).get(name, 1.0) for name in names], dtype=np.float64)
    p /= p.sum()
    outcomes = []
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="ccjax-fuzz-") as tmp:
        for index in range(n_cases) if only is None else [only]:
            name = names[np.random.default_rng([seed, index, 1]).choice(len(names), p=p)]
            started = time.perf_counter()
            outcome = run_case(name, cases[name], seed, index, pathlib.Path(tmp), time_limit=time_limit, errors=errors)
            outcome.seconds = time.perf_counter() - started
            outcomes.append(outcome)
    return Report(seed, outcomes, time.perf_counter() - start)


# ---------------------------------------------------------------------------------------------- checks


def check_mesh(mesh: Mesh) -> None:
    """A mesh that was accepted is a valid one: consistent sizes, tags in range, one level of refinement that
    is a valid mesh with stencil rows summing to 1."""
    expect(isinstance(mesh, Mesh), f"not a Mesh: {type(mesh).__name__}")
    expect(mesh.n_faces >= 1 and (mesh.face_sizes >= 3).all(), "accepted a mesh without faces or with small faces")
    expect(mesh.face_verts.min() >= 0 and mesh.face_verts.max() < mesh.n_vertices, "vertex index out of range")
    expect(np.isfinite(mesh.edge_sharpness).all() and (mesh.edge_sharpness >= 0).all(), "bad edge sharpness")
    expect(np.isfinite(mesh.vertex_sharpness).all() and (mesh.vertex_sharpness >= 0).all(), "bad vertex sharpness")
    expect(mesh.edge_sharpness.shape == (mesh.n_edges,) and mesh.vertex_sharpness.shape == (mesh.n_vertices,)
           and mesh.holes.shape == (mesh.n_faces,), "tag arrays of the wrong shape")
    if mesh.n_corners > 4000:
        return
    child, stencils = ccjax.refine(mesh)
    check_stencils(stencils, child.n_vertices, mesh.n_vertices)
    expect(child.n_faces == mesh.n_corners and (child.face_sizes == 4).all(), "refined faces are not quads")
    again = Mesh(child.faces_list(), child.n_vertices)  # the child passes the topology checks
    expect(again.n_edges == child.n_edges, "refined mesh's edges differ from a validated copy's")


def check_stencils(matrix, n_out: int, n_in: int) -> None:
    """A stencil matrix: shape `(n_out, n_in)`, finite non-negative weights, rows summing to 1."""
    matrix = sp.csr_array(matrix)
    expect(matrix.shape == (n_out, n_in), f"stencil matrix of shape {matrix.shape}, expected {(n_out, n_in)}")
    expect(np.isfinite(matrix.data).all(), "stencil weights with NaN or Inf")
    expect(np.allclose(matrix.sum(axis=1), 1.0, atol=1e-12), "stencil rows do not sum to 1")


def check_finite(array, what: str, shape=None) -> np.ndarray:
    """`array` as numpy, after checking it is finite (and of `shape`)."""
    array = np.asarray(array)
    if shape is not None:
        expect(array.shape == tuple(shape), f"{what} of shape {array.shape}, expected {tuple(shape)}")
    expect(np.isfinite(array).all(), f"{what} holds NaN or Inf for finite input")
    return array


def check_loaded(mesh: Mesh, positions, tmp: pathlib.Path) -> None:
    """A loaded cage: a valid mesh, finite `(n_vertices, 3)` positions, and `save_obj` -> `load_obj` gives them
    back (topology and tags exactly, positions to 9 digits); refined positions stay finite."""
    check_mesh(mesh)
    check_finite(positions, "positions", (mesh.n_vertices, 3))
    path = tmp / "round_trip.obj"
    ccjax.save_obj(path, mesh, positions)
    again, positions_again = ccjax.load_obj(path)
    expect(again == mesh, "save_obj -> load_obj changed the mesh or its tags")
    expect(np.allclose(positions_again, positions, rtol=1e-8, atol=0), "save_obj -> load_obj changed positions")
    if mesh.n_corners <= 4000:
        _, refined = ccjax.subdivide(mesh, positions, 1)
        check_finite(refined, "refined positions")


# ---------------------------------------------------------------------------------------- OBJ mutations

_UNICODE = ["\u00a0", "\u2003", "\u200b", "\ufeff", "\u2028", "\x85", "\x0b", "\x0c", "\x00", "é", "²", "٣", "∞",
            "−", "１", "\U0001F600", "\r", "\t"]
_BAD_INDICES = ["0", "-1", "-0", "+1", "1.5", "1e3", "nan", "inf", "", "/", "1//", "1/2/3", "//1", "0x1", "1_0", "٣",
                "²", str(2**31), str(2**63), str(2**64), str(-(2**63) - 1), "9" * 30, "-" + "9" * 30]
_BAD_NUMBERS = ["nan", "inf", "-inf", "1e300", "-1e300", "1e-300", "1e308", "1e309", "-1e309", "1,5", "", "0x1p3",
                "infinity", "1e", "--1", "１", "1e-8", "1e8", "-0", "NaN", "+inf", "٣"]
_TAG_NAMES = ["crease", "corner", "hole", "interpolateboundary", "creasemethod", "smoothtriangles", "vertexedit",
              "facevaryingpropagatecorners", "bogus", "Crease", "crease\x00"]
_TAG_COUNTS = ["2/1/0", "4/2/0", "1/1/0", "1/0/0", "0/0/1", "0/0/0", "-2/1/0", "1/0", "a/b/c", "999999999999/0/0",
               "²/1/0", "٢/1/0", "2/1/0/0", "2//0", "2/-1/0", "0/1/0", "3/1/0", "2/2/0", " / / "]


def _tag_value(rng, n_vertices: int, n_faces: int) -> str:
    which = rng.integers(0, 10)
    if which < 4:
        return str(int(rng.integers(-1, max(n_vertices, n_faces) + 2)))
    if which < 7:
        return f"{rng.choice([0.0, 0.5, 1.0, 2.7, 10.0, 1e300, -1.0]):g}"
    return str(rng.choice(_BAD_NUMBERS + _BAD_INDICES + ["normal", "chaikin", "smooth", "catmark", "x"]))


def _random_tag_line(rng, n_vertices: int, n_faces: int) -> str:
    name = str(rng.choice(_TAG_NAMES))
    counts = str(rng.choice(_TAG_COUNTS))
    values = [_tag_value(rng, n_vertices, n_faces) for _ in range(int(rng.integers(0, 7)))]
    if rng.random() < 0.5 and name in ("crease", "corner", "hole"):  # well-formed counts for the values
        ints = int(rng.integers(0, 5)) * (2 if name == "crease" else 1)
        floats = 0 if name == "hole" else int(rng.choice([1, max(ints // (2 if name == "crease" else 1), 1)]))
        counts = f"{ints}/{floats}/0"
        values = [str(int(rng.integers(-1, n_vertices + 1))) for _ in range(ints)]
        values += [f"{rng.choice([0.0, 1.0, 3.5, 10.0, -2.0, np.nan, np.inf]):g}" for _ in range(floats)]
    return " ".join(["t", name, counts] + values)


def _replace_word(rng, lines: list, kind: str, choices: list) -> None:
    rows = [i for i, line in enumerate(lines) if line.split()[:1] == [kind]]
    if not rows:
        return
    i = int(rng.choice(rows))
    words = lines[i].split()
    if len(words) > 1:
        words[int(rng.integers(1, len(words)))] = str(rng.choice(choices))
    lines[i] = " ".join(words)


def mutate_obj(rng, text: str) -> bytes:
    """One to three random mutations of an OBJ file's text, returned as the bytes to write."""
    lines = text.splitlines()
    n_vertices = sum(line.startswith("v ") for line in lines)
    n_faces = sum(line.startswith("f ") for line in lines)
    data = None
    for _ in range(int(rng.integers(1, 4))):
        op = int(rng.integers(0, 16))
        if not lines:
            lines = [""]
        i = int(rng.integers(0, len(lines)))
        if op == 0:  # truncate a line
            lines[i] = lines[i][: int(rng.integers(0, len(lines[i]) + 1))]
        elif op == 1:  # truncate the file
            lines = lines[: i]
        elif op == 2:  # delete, duplicate or swap lines
            j = int(rng.integers(0, len(lines)))
            choice = rng.integers(0, 3)
            if choice == 0:
                del lines[i]
            elif choice == 1:
                lines.insert(j, lines[i])
            else:
                lines[i], lines[j] = lines[j], lines[i]
        elif op == 3:  # a face index replaced
            _replace_word(rng, lines, "f", _BAD_INDICES + [str(n_vertices), str(n_vertices + 1), str(-n_vertices)])
        elif op == 4:  # a coordinate replaced
            _replace_word(rng, lines, "v", _BAD_NUMBERS)
        elif op == 5:  # a tag line added
            lines.insert(i, _random_tag_line(rng, n_vertices, n_faces))
        elif op == 6:  # a word of a tag line replaced
            _replace_word(rng, lines, "t", _BAD_NUMBERS + _BAD_INDICES + _TAG_COUNTS)
        elif op == 7:  # unicode inserted in a line
            line = lines[i]
            at = int(rng.integers(0, len(line) + 1))
            lines[i] = line[:at] + str(rng.choice(_UNICODE)) + line[at:]
        elif op == 8:  # whitespace: tabs, runs of spaces, trailing blanks
            lines = [line.replace(" ", str(rng.choice(["\t", "  ", " \t "]))) + str(rng.choice(["", " ", "\t"]))
                     for line in lines]
        elif op == 9:  # empty or comment-only files
            lines = [str(rng.choice(["", "# nothing", " ", "\t"]))] * int(rng.integers(0, 3))
        elif op == 10:  # drop every face or every vertex
            kind = str(rng.choice(["f", "v"]))
            lines = [line for line in lines if not line.startswith(kind + " ")]
        elif op == 11:  # faces with texture/normal indices or negative (relative) indices
            lines = _relative_faces(rng, lines)
        elif op == 12:  # a random record
            lines.insert(i, str(rng.choice(["l 1 2", "p 1", "vt 0 0", "vn 0 0 1", "g x", "s off", "o name", "q 1 2 3",
                                            "mtllib a.mtl", "usemtl m", "v", "f", "t", "v 1 2 3 4 5 6", "f 1 1 1"])))
        elif op == 13:  # huge face: every vertex
            lines.append("f " + " ".join(str(k) for k in range(1, n_vertices + 1)))
        elif op == 14:  # random bytes in the file
            data = _random_bytes(rng, "\n".join(lines).encode())
        else:  # line endings
            data = None
            newline = str(rng.choice(["\r\n", "\r", "\n\n"]))
            return _encode(rng, newline.join(lines) + newline)
    if data is not None:
        return data
    return _encode(rng, "\n".join(lines) + ("\n" if rng.random() < 0.8 else ""))


def _encode(rng, text: str) -> bytes:
    if rng.random() < 0.05:
        return "\ufeff".encode() + text.encode("utf-8", errors="surrogatepass")  # a byte-order mark
    return text.encode("utf-8", errors="surrogatepass")


def _random_bytes(rng, data: bytes) -> bytes:
    data = bytearray(data)
    for _ in range(int(rng.integers(1, 6))):
        at = int(rng.integers(0, len(data) + 1))
        data[at:at] = bytes(rng.integers(0, 256, size=int(rng.integers(1, 8)), dtype=np.uint8))
    return bytes(data)


def _relative_faces(rng, lines: list) -> list:
    out, n = [], 0
    for line in lines:
        words = line.split()
        if words[:1] == ["v"]:
            n += 1
        if words[:1] == ["f"] and n:
            try:
                indices = [int(w.split("/")[0]) for w in words[1:]]
            except ValueError:
                out.append(line)
                continue
            relative = rng.random() < 0.5
            words = ["f"] + [(str(k - n - 1) if relative and 0 < k <= n else str(k)) + str(rng.choice(["", "/1", "//1",
                                                                                                         "/1/1"]))
                             for k in indices]
            line = " ".join(words)
        out.append(line)
    return out


def _base_text(rng) -> tuple[str, str]:
    name = str(rng.choice(BASE_SHAPES))
    return name, (DATA / f"{name}.obj").read_text()


def case_obj_mutation(rng, tmp):
    """A mutated OpenSubdiv shape read with `load_obj` (and, if it loads, checked and round-tripped)."""
    _, text = _base_text(rng)
    path = tmp / "mutated.obj"
    path.write_bytes(mutate_obj(rng, text))
    boundary = pick(rng, [None, None, None, "edge_only", "none", "edge_and_corner", "bogus"])
    mesh, positions = ccjax.load_obj(path, boundary=None if boundary is None else str(boundary))
    check_loaded(mesh, positions, tmp)


def case_obj_equivalent(rng, tmp):
    """A rewrite that must read as the same cage: CRLF, tabs, blank lines, comments, a byte-order mark,
    relative and `v/vt/vn` face indices, skipped records."""
    name, text = _base_text(rng)
    path = tmp / "original.obj"
    path.write_text(text)
    try:
        expected = ccjax.load_obj(path)
    except ERRORS:
        return
    lines = text.splitlines()
    lines = _relative_faces(rng, lines) if rng.random() < 0.5 else lines
    extras = ["", "# comment", "vt 0.5 0.5", "vn 0 0 1", "s 1", "g group", "o object", "usemtl m"]
    lines = [line + (str(rng.choice(["", " ", "\t", " # trailing"])) if not line.startswith("#") else "")
             for line in lines]
    for _ in range(int(rng.integers(0, 4))):
        lines.insert(int(rng.integers(0, len(lines) + 1)), str(rng.choice(extras)))
    if rng.random() < 0.5:
        lines = [line.replace(" ", str(rng.choice(["\t", "  "]))) for line in lines]
    newline = str(rng.choice(["\n", "\r\n", "\r"]))
    data = (newline.join(lines) + newline).encode()
    if rng.random() < 0.3:
        data = "\ufeff".encode() + data
    path = tmp / "rewritten.obj"
    path.write_bytes(data)
    try:
        mesh, positions = ccjax.load_obj(path)
    except ERRORS as error:
        raise Failed(f"{name}: an equivalent rewrite of a valid file is rejected: {error}") from None
    expect(mesh == expected[0], f"{name}: an equivalent rewrite of the file reads as a different mesh")
    expect(np.array_equal(positions, expected[1]), f"{name}: an equivalent rewrite reads different positions")


# ---------------------------------------------------------------------------------------- random meshes

def random_faces(rng, n_vertices: int | None = None) -> list:
    """Random polygons over a few vertices (mostly small, sometimes degenerate or repeating vertices)."""
    n_vertices = n_vertices or int(rng.integers(3, 12))
    faces = []
    for _ in range(int(rng.integers(1, 8))):
        size = int(rng.choice([3, 3, 4, 4, 4, 5, 6, 2, 1, 0, 9]))
        if size <= n_vertices and rng.random() < 0.9:
            faces.append(rng.choice(n_vertices, size=size, replace=False).tolist())
        else:
            faces.append(rng.integers(0, n_vertices, size=size).tolist())
    return faces


_WEIRD_INDICES = [-1, -(2**31), 2**31 - 1, 2**31, 2**63 - 1, 2**63, 2**64, -(2**63) - 1, 10**12, 1.5, 2.0, np.nan,
                  np.inf, "1", None, True, 1 + 0j, [1], (), np.int8(3), np.uint64(2**63), np.float32(2.0)]


def _weird_faces(rng, faces: list) -> object:
    """`faces` with a weird index or container (or as an array of a random dtype)."""
    faces = [list(face) for face in faces]
    which = int(rng.integers(0, 6))
    if which == 0 and faces and faces[0]:
        f = int(rng.integers(0, len(faces)))
        if faces[f]:
            faces[f][int(rng.integers(0, len(faces[f])))] = _WEIRD_INDICES[int(rng.integers(0, len(_WEIRD_INDICES)))]
        return faces
    if which == 1:
        sizes = {len(face) for face in faces}
        if len(sizes) == 1:
            dtype = rng.choice(["int64", "int32", "uint32", "uint64", "float64", "float32", "int8", "object", "bool"])
            try:
                return np.asarray(faces, dtype=str(dtype))
            except (OverflowError, ValueError):
                return faces
        return faces
    if which == 2:
        return [tuple(face) for face in faces] if rng.random() < 0.5 else tuple(faces)
    if which == 3:
        return pick(rng, [np.arange(6), np.zeros((2, 3, 1), int), "0 1 2", b"\x00\x01\x02", {0: [0, 1, 2]},
                           [{0, 1, 2}], [np.array([0, 1, 2])], [range(3)], [[0, 1, 2], 3], [], [[]], 5, None,
                           np.zeros((0, 3), int), [b"abc"], ["012"]], )
    return faces


def case_mesh_faces(rng, tmp):
    """`Mesh` of random (often invalid) faces, vertex counts and dtypes."""
    faces = random_faces(rng)
    arg = _weird_faces(rng, faces) if rng.random() < 0.5 else faces
    n_vertices = pick(rng, [None, None, None, 0, 3, 12, 100, -1, 2**31, 2.0, "12", True])
    mesh = Mesh(arg) if n_vertices is None else Mesh(arg, n_vertices)
    check_mesh(mesh)
    expected = [list(map(int, face)) for face in (arg.tolist() if isinstance(arg, np.ndarray) else arg)]
    expect(mesh.faces_list() == expected, f"faces {expected} read as {mesh.faces_list()}")


# --------------------------------------------------------------------------------------- valid meshes


def valid_mesh(rng) -> tuple[Mesh, np.ndarray]:
    """A random valid cage with positions: a grid, cylinder or torus of mixed polygons, a fan, a strip or a
    small OpenSubdiv shape."""
    which = int(rng.integers(0, 5))
    if which == 0:
        name = str(rng.choice(BASE_SHAPES))
        try:
            return ccjax.load_obj(DATA / f"{name}.obj")
        except ERRORS:
            return _grid_mesh(rng)
    if which == 1:
        n = int(rng.integers(3, 12))
        faces = [[0, 1 + k, 1 + (k + 1) % n] for k in range(n)]  # a closed fan is a disk around vertex 0
        open_fan = rng.random() < 0.5
        faces = faces[:-1] if open_fan else faces
        angle = 2 * np.pi * np.arange(n) / n
        positions = np.concatenate([[[0, 0, 1]], np.stack([np.cos(angle), np.sin(angle), 0 * angle], 1)])
        return Mesh(faces, n + 1), positions + rng.normal(scale=0.05, size=positions.shape)
    if which == 2:
        n = int(rng.integers(1, 8))
        faces = [[2 * k, 2 * k + 2, 2 * k + 3, 2 * k + 1] for k in range(n)]  # a strip of quads
        x = np.repeat(np.arange(n + 1), 2)
        positions = np.stack([x, np.tile([0, 1], n + 1), rng.normal(scale=0.1, size=2 * n + 2)], 1)
        return Mesh(faces, 2 * n + 2), positions.astype(np.float64)
    return _grid_mesh(rng)


def _grid_mesh(rng) -> tuple[Mesh, np.ndarray]:
    n, m = int(rng.integers(1, 5)), int(rng.integers(1, 5))
    wrap_u, wrap_v = bool(rng.random() < 0.3) and n >= 3, bool(rng.random() < 0.3) and m >= 3
    nu, nv = n + (not wrap_u), m + (not wrap_v)
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")

    def vid(a, b):
        return (a % nu) * nv + (b % nv)

    quads = np.stack([vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)], axis=-1).reshape(-1, 4)
    faces = []
    for quad in quads.tolist():  # tiny generated meshes: a loop here is test-data construction only
        if rng.random() < 0.3:
            faces += [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]]
        else:
            faces.append(quad)
    gi, gj = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    positions = np.stack([gi, gj, rng.normal(scale=0.2, size=gi.shape)], axis=-1).reshape(-1, 3).astype(np.float64)
    return Mesh(faces, nu * nv, boundary=str(rng.choice(["edge_only", "edge_and_corner", "none"]))), positions


# ----------------------------------------------------------------------------------------------- tags

_WEIRD_SHARPNESS = [0.0, 0.5, 1.0, 2.7, 10.0, 11.0, 1e300, -1.0, -0.0, np.nan, np.inf, "2", "x", None, 1j, [1.0],
                    True, np.float32(3.0)]


def _random_sharpness(rng):
    return _WEIRD_SHARPNESS[int(rng.integers(0, len(_WEIRD_SHARPNESS)))] if rng.random() < 0.3 else \
        float(rng.choice([0.0, 0.5, 1.0, 2.5, 10.0]))


def _random_edge_tags(rng, mesh: Mesh):
    """Crease tags in a random form: `{(a, b): s}`, `(pairs, values)`, or a dense list/array; sometimes bad."""
    k = int(rng.integers(0, 5))
    pairs = mesh.edges[rng.integers(0, mesh.n_edges, size=k)].tolist()
    for pair in pairs:
        if rng.random() < 0.5:
            pair.reverse()
    if rng.random() < 0.2 and pairs:
        pairs[0][int(rng.integers(0, 2))] = _WEIRD_INDICES[int(rng.integers(0, len(_WEIRD_INDICES)))]
    if rng.random() < 0.1:
        pairs.append([int(rng.integers(0, mesh.n_vertices)), int(rng.integers(0, mesh.n_vertices))])
    values = [_random_sharpness(rng) for _ in pairs]
    form = int(rng.integers(0, 6))
    if form == 0:
        try:
            return {tuple(pair): value for pair, value in zip(pairs, values)}
        except TypeError:
            return dict(enumerate(values))
    if form == 1:
        return (pairs, values)
    if form == 2:
        return (np.asarray(pairs, dtype=object) if pairs else np.zeros((0, 2), int), rng.choice([1.0, 2.0, -1.0]))
    if form == 3:
        dense = np.zeros(mesh.n_edges + int(rng.choice([0, 0, 0, 1, -1])))
        dense[rng.integers(0, max(len(dense), 1), size=min(k, len(dense)))] = rng.choice([1.0, 10.0, np.nan, -1.0])
        return dense.tolist() if rng.random() < 0.5 else dense
    if form == 4:
        return pick(rng, [None, 1.0, "sharp", [1.0], {}, ([], []), (pairs,), {(0, 1, 2): 1.0}, [[0, 1]]])
    return None


def _random_vertex_tags(rng, mesh: Mesh):
    k = int(rng.integers(0, 4))
    verts = rng.integers(0, mesh.n_vertices, size=k).tolist()
    if rng.random() < 0.2 and verts:
        verts[0] = _WEIRD_INDICES[int(rng.integers(0, len(_WEIRD_INDICES)))]
    values = [_random_sharpness(rng) for _ in verts]
    form = int(rng.integers(0, 5))
    if form == 0:
        try:
            return dict(zip(verts, values))
        except TypeError:
            return None
    if form == 1:
        return (verts, values)
    if form == 2:
        dense = np.zeros(mesh.n_vertices + int(rng.choice([0, 0, 0, 1])))
        if verts and type(verts[0]) is int and 0 <= verts[0] < len(dense):
            dense[verts[0]] = 2.0
        return dense if rng.random() < 0.5 else dense.tolist()
    if form == 3:
        return pick(rng, [None, 2.0, [True] * mesh.n_vertices, np.ones(mesh.n_vertices, bool), "x", {-1: 1.0}])
    return None


def _random_holes(rng, mesh: Mesh):
    form = int(rng.integers(0, 6))
    faces = rng.integers(0, mesh.n_faces, size=int(rng.integers(0, 3))).tolist()
    if form == 0:
        return faces
    if form == 1:
        return np.asarray(faces, dtype=rng.choice(["int64", "int32", "float64", "uint8"]))
    if form == 2:
        mask = rng.random(mesh.n_faces + int(rng.choice([0, 0, 1]))) < 0.3
        return mask if rng.random() < 0.5 else mask.tolist()
    if form == 3:
        return pick(rng, [None, 0, -1, mesh.n_faces, 2**64, 0.5, [None], "0", {0: True}, {0}, [[0]], [[0], [0, 0]],
                           (0,), np.array([True]), []])
    return None


def reference_tags(mesh: Mesh, edge_sharpness, vertex_sharpness, holes):
    """Dense tags computed the slow, obvious way (only for valid, simple forms), or `None` if not simple."""
    edges = np.zeros(mesh.n_edges)
    if isinstance(edge_sharpness, dict):
        for (a, b), s in edge_sharpness.items():
            e = int(np.flatnonzero((mesh.edges == sorted((int(a), int(b)))).all(axis=1))[0])
            edges[e] = max(edges[e], float(s))
    elif edge_sharpness is not None:
        return None
    verts = np.zeros(mesh.n_vertices)
    if isinstance(vertex_sharpness, dict):
        for v, s in vertex_sharpness.items():
            verts[int(v)] = max(verts[int(v)], float(s))
    elif vertex_sharpness is not None:
        return None
    mask = np.zeros(mesh.n_faces, bool)
    if isinstance(holes, list) and all(isinstance(f, int) and not isinstance(f, bool) for f in holes):
        mask[holes] = True
    elif holes is not None:
        return None
    return edges, verts, mask


def case_mesh_tags(rng, tmp):
    """`Mesh(faces, edge_sharpness=..., vertex_sharpness=..., holes=...)` with tags in every form (and bad ones),
    checked against a reference where the form is simple; and `with_tags` gives the same mesh."""
    base, _ = valid_mesh(rng)
    edges, verts, holes = _random_edge_tags(rng, base), _random_vertex_tags(rng, base), _random_holes(rng, base)
    options = {"boundary": base.boundary, "crease_method": base.crease_method, "triangle_rule": base.triangle_rule}
    if rng.random() < 0.3:
        options[str(rng.choice(["boundary", "crease_method", "triangle_rule"]))] = pick(rng, 
            ["edge_only", "none", "edge_and_corner", "uniform", "chaikin", "catmark", "smooth", "bogus", None, 1])
    mesh = Mesh(base.faces_list(), base.n_vertices, edge_sharpness=edges, vertex_sharpness=verts, holes=holes,
                **options)
    check_mesh(mesh)
    expect(mesh == base.with_tags(edge_sharpness=edges, vertex_sharpness=verts, holes=holes, **options),
           "with_tags gives a different mesh from the constructor")
    reference = reference_tags(base, edges, verts, holes)
    if reference is not None:
        expect(np.array_equal(mesh.edge_sharpness, reference[0]), f"edge tags {edges!r} stored wrongly")
        expect(np.array_equal(mesh.vertex_sharpness, reference[1]), f"vertex tags {verts!r} stored wrongly")
        expect(np.array_equal(mesh.holes, reference[2]), f"holes {holes!r} stored wrongly")


# ------------------------------------------------------------------------------------------- positions

_POSITION_VALUES = [np.nan, np.inf, -np.inf, 1e300, -1e300, 1e308, 1e-300, 1e-8, 1e8, 0.0]


def random_positions(rng, n_vertices: int, d: int = 3):
    """Positions of a random dtype, shape and content (mostly valid, sometimes NaN, huge, ragged or text)."""
    which = int(rng.integers(0, 12))
    points = rng.normal(size=(n_vertices, d))
    if which == 0:
        points[int(rng.integers(0, n_vertices)), int(rng.integers(0, d))] = rng.choice(_POSITION_VALUES)
    elif which == 1:
        points = points * rng.choice([1e-8, 1e8, 1e150, 1e300])
    elif which == 2:
        return points.astype(rng.choice(["float32", "float16", "int64", "int8", "bool", "complex128", "object"]))
    elif which == 3:
        return pick(rng, [points[:-1], points[:, :2], points[None], points.ravel(), np.zeros((n_vertices, 0)),
                           points.T, "points", None, [[1.0, 2.0], [3.0]], points.tolist(), points + 0j])
    return points


def case_subdivide(rng, tmp):
    """`subdivide`, `hierarchy` and `refine` with random levels and positions; refined positions are finite and
    equal the composite matrix applied to the cage."""
    mesh, positions = valid_mesh(rng)
    points = random_positions(rng, mesh.n_vertices, int(rng.choice([3, 3, 1, 2, 4])))
    levels = pick(rng, [0, 1, 1, 2, -1, True, 2.0, "1", None, 40, np.int64(1)])
    fine, refined = ccjax.subdivide(mesh, points, levels)
    h = ccjax.hierarchy(mesh, levels)
    expect(fine == h.mesh, "subdivide's mesh differs from hierarchy's")
    check_stencils(h.composite(), fine.n_vertices, mesh.n_vertices)
    cage = np.asarray(points, dtype=np.float64)
    check_finite(refined, "refined positions", (fine.n_vertices, cage.shape[1]))
    expected = h.composite() @ cage
    scale = np.abs(cage).max(initial=0.0)
    expect(np.allclose(refined, expected, rtol=1e-12, atol=1e-13 * scale), "subdivide disagrees with the composite")


def case_save_obj(rng, tmp):
    """`save_obj` of random positions: a written file always reads back as the same cage."""
    mesh, _ = valid_mesh(rng)
    if rng.random() < 0.3:
        mesh = mesh.with_tags(edge_sharpness={tuple(mesh.edges[0]): float(rng.choice([1.0, 10.0]))},
                              holes=[0] if rng.random() < 0.5 else None)
    points = random_positions(rng, mesh.n_vertices)
    path = tmp / "saved.obj"
    ccjax.save_obj(path, mesh, points)
    again, positions = ccjax.load_obj(path)
    expect(again == mesh, "save_obj wrote a file that reads as another mesh")
    expect(np.allclose(positions, np.asarray(points, np.float64), rtol=1e-8, atol=0), "save_obj lost positions")


# ----------------------------------------------------------------------------------------------- scans


def case_load_scan(rng, tmp):
    """`load_scan` of random files: point lists with junk, numpy arrays of any shape and dtype, broken meshes."""
    which = int(rng.integers(0, 6))
    points = rng.normal(size=(int(rng.integers(0, 30)), int(rng.choice([3, 3, 6, 2]))))
    if points.size and rng.random() < 0.3:
        points[int(rng.integers(0, len(points))), 0] = rng.choice(_POSITION_VALUES)
    if which == 0:
        path = tmp / str(rng.choice(["scan.xyz", "scan.txt", "scan.pts"]))
        lines = [" ".join(f"{x:.6g}" for x in row) for row in points]
        for _ in range(int(rng.integers(0, 3))):
            lines.insert(int(rng.integers(0, len(lines) + 1)), str(rng.choice(
                ["# comment", "// note", "", "1 2", "a b c", "1,2,3", "1 2 3 4 5", "nan nan nan", "1e400 0 0",
                 "\x00\x01", "١ ٢ ٣"])))
        path.write_bytes(mutate_obj(rng, "\n".join(lines)) if rng.random() < 0.2 else "\n".join(lines).encode())
    elif which == 1:
        path = tmp / "scan.npy"
        with np.errstate(over="ignore", invalid="ignore"):  # casting NaN or 1e300 to float16/int64
            array = points.astype(rng.choice(["float64", "float32", "int64", "complex128", "bool", "float16"]))
        if rng.random() < 0.2:
            array = pick(rng, [array.ravel(), array[None], np.zeros(()), np.array(["a", "b", "c"])])
        np.save(path, array)
    elif which == 2:
        path = tmp / "scan.npz"
        keys = {"points": points}
        if rng.random() < 0.3:
            keys = {"xyz": points}
        if rng.random() < 0.3:
            keys["vertices"] = rng.normal(size=(4, 3))
            keys["faces"] = pick(rng, [np.array([[0, 1, 2], [0, 2, 3]]), np.array([[0, 1, 9]]), np.zeros((0, 3), int),
                                        np.array([[0.5, 1, 2]]), np.array([0, 1, 2])])
        np.savez(path, **keys)
    elif which == 3:
        path = tmp / str(rng.choice(["scan.ply", "scan.stl", "scan.off", "scan.obj", "scan.glb"]))
        data = bytes(rng.integers(0, 256, size=int(rng.integers(0, 200)), dtype=np.uint8))
        if rng.random() < 0.5:
            data = b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n" \
                   b"end_header\n0 0 0\n1 0 0\n" + data
        path.write_bytes(data)
    elif which == 4:
        path = tmp / "scan.obj"
        name = str(rng.choice(BASE_SHAPES))
        path.write_bytes(mutate_obj(rng, (DATA / f"{name}.obj").read_text()))
    else:
        path = tmp / str(rng.choice(["scan.xyz.gz", "scan", "scan.PLY", "scan.NPY"]))
        np.save(tmp / "x.npy", points)
        path.write_bytes((tmp / "x.npy").read_bytes())
    n_points = pick(rng, [None, None, 5, 1, 0, -1, 10**6, 2.5, "10"])
    loaded, surface = ccjax.load_scan(path, n_points=n_points, seed=int(rng.integers(0, 100)))
    array = check_finite(loaded, "scan points")
    expect(array.ndim == 2 and array.shape[1] == 3 and len(array) >= 1, f"scan points of shape {array.shape}")
    if n_points is not None and surface is not None:
        expect(len(array) == n_points, f"asked for {n_points} points, got {len(array)}")


# ------------------------------------------------------------------------------------- mesh methods, CLI


def case_mesh_methods(rng, tmp):
    """`edge_index`, `with_tags`, `without_holes`, `triangles`, `ptex_faces`, rotation order and trimesh interop
    on random valid meshes, each checked against its definition."""
    mesh, positions = valid_mesh(rng)
    pairs = rng.integers(-2, mesh.n_vertices + 2, size=(int(rng.integers(0, 6)), 2))
    if rng.random() < 0.5:
        pairs = np.concatenate([pairs, mesh.edges[rng.integers(0, mesh.n_edges, size=3)][:, ::-1]])
    found = mesh.edge_index(pairs)
    edge_set = {tuple(e) for e in mesh.edges.tolist()}
    for pair, index in zip(pairs.tolist(), found.tolist()):
        key = tuple(sorted(pair))
        expect((index >= 0) == (key in edge_set), f"edge_index({pair}) = {index}")
        expect(index < 0 or tuple(mesh.edges[index]) == key, f"edge_index({pair}) names edge {index}")
    holes = rng.random(mesh.n_faces) < 0.3
    tagged = mesh.with_tags(holes=holes, **({"boundary": pick(rng, ["none", "edge_and_corner", "bogus"])}
                                            if rng.random() < 0.3 else {}))
    visible = tagged.without_holes()
    expect(visible.n_faces == mesh.n_faces - np.count_nonzero(ccjax._topology.mesh.effective_holes(tagged)),
           "without_holes kept the wrong faces")
    tris = mesh.triangles()
    expect(len(tris) == int((mesh.face_sizes - 2).sum()), "triangles() count")
    face, corner = mesh.ptex_faces()
    expect(len(face) == mesh.n_ptex_faces and (corner < mesh.face_sizes[face]).all(), "ptex_faces")
    ring, offsets = mesh.vertex_corners, mesh.vertex_corner_offsets
    expect(np.array_equal(mesh.face_verts[ring], np.repeat(np.arange(mesh.n_vertices), np.diff(offsets))),
           "vertex_corners groups corners by vertex")
    tm = ccjax.to_trimesh(mesh.with_tags(boundary="edge_only", holes=None), positions)
    again, again_positions = ccjax.from_trimesh(tm)
    expect(again.n_faces == len(tris) and np.array_equal(again.face_verts, tris.ravel())
           and np.array_equal(again_positions, positions), "to_trimesh -> from_trimesh")


def case_cli(rng, tmp):
    """`ccjax info` and `ccjax subdivide` on mutated files and random options: exit code 0 with an output file,
    or 2 with a message; never a traceback."""
    from ccjax import cli

    _, text = _base_text(rng)
    path = tmp / "cli.obj"
    path.write_bytes(mutate_obj(rng, text) if rng.random() < 0.7 else text.encode())
    out = tmp / "cli_out.obj"
    if out.exists():
        out.unlink()
    argv = [str(rng.choice(["info", "subdivide"])), pick(rng, [str(path), str(path), str(tmp / "missing.obj"),
                                                                 str(tmp), "spot", str(tmp / "x.ply")])]
    if argv[0] == "subdivide":
        argv += [str(out), "--levels", str(pick(rng, [0, 1, 1, 2, -1, 40]))] + (["--limit"] if rng.random() < 0.1
                                                                               else [])
    if rng.random() < 0.3:
        argv += ["--boundary", str(rng.choice(["edge_only", "none", "edge_and_corner"]))]
    try:
        with contextlib.redirect_stdout(open(os.devnull, "w")), contextlib.redirect_stderr(open(os.devnull, "w")):
            code = cli.main(argv)
    except SystemExit as exit_:  # argparse
        code = exit_.code
    expect(code in (0, 2), f"ccjax {' '.join(argv)} exited with {code}")
    if code == 2:  # counted as the clear error it is
        raise ccjax.InputError(f"ccjax {' '.join(argv)} exited with 2")
    if code == 0 and argv[0] == "subdivide":
        mesh, positions = ccjax.load_obj(out)
        check_finite(positions, "subdivided positions")


def case_bundled(rng, tmp):
    """Bundled data by name (unknown names are `InputError`s)."""
    name = pick(rng, ["spot", "spot-points", "bogus", "", "SPOT", None])
    if rng.random() < 0.5:
        mesh, positions = ccjax.bundled_cage(name, boundary=pick(rng, [None, "none", "bogus"]))
        check_mesh(mesh)
    else:
        points, surface = ccjax.bundled_scan(name)
        check_finite(points, "bundled scan")


def case_cages(rng, tmp):
    """`sphere_cage`, `enclosing_sphere_cage` and `surface_distance` / `limit_surface_mesh` with random
    arguments and targets (coincident, collinear, planar, NaN, huge)."""
    n = pick(rng, [1, 2, 3, 0, -1, 2.5, "3", None, True])
    points = _random_targets(rng)
    which = int(rng.integers(0, 3))
    if which == 0:
        mesh, positions = ccjax.sphere_cage(n)
    else:
        mesh, positions = ccjax.enclosing_sphere_cage(points, n, inflate=pick(rng, [1.15, 1.15, 0.0, -1.0, np.nan]))
    check_mesh(mesh)
    check_finite(positions, "sphere cage", (mesh.n_vertices, 3))
    if which == 2:
        levels = pick(rng, [None, 1, 2, 0, -1, 1.5])
        distance = ccjax.surface_distance(mesh, positions, points, levels=levels, n_samples=200)
        expect(all(np.isfinite(v) and v >= 0 for v in distance.relative().values()), f"distances {distance}")


def _random_targets(rng, n: int | None = None) -> np.ndarray:
    """Target points: a noisy blob, sometimes degenerate (coincident, collinear, planar) or with bad values."""
    n = n or int(rng.choice([1, 2, 5, 64, 200]))
    points = rng.normal(size=(n, 3)) * pick(rng, [1.0, 1.0, 1e-8, 1e8])
    which = int(rng.integers(0, 8))
    if which == 0:
        points[:] = points[0]  # coincident
    elif which == 1:
        points[:, 1:] = 0  # collinear
    elif which == 2:
        points[:, 2] = 0  # planar
    elif which == 3:
        points[int(rng.integers(0, n))] = pick(rng, [np.nan, np.inf, 1e300])
    return points


HOST_CASES = {
    "obj_mutation": case_obj_mutation,
    "obj_equivalent": case_obj_equivalent,
    "mesh_faces": case_mesh_faces,
    "mesh_tags": case_mesh_tags,
    "subdivide": case_subdivide,
    "save_obj": case_save_obj,
    "load_scan": case_load_scan,
    "mesh_methods": case_mesh_methods,
    "cli": case_cli,
    "bundled": case_bundled,
    "cages": case_cages,
}
HOST_WEIGHTS = {"bundled": 0.2, "mesh_faces": 0.7, "cages": 0.3}
"""Relative frequencies (1 for the cases not named)."""
"""The host cases (no JAX): fast, most of every run."""

# ---------------------------------------------------------------------------------------- device cases
#
# Each distinct topology compiles its own kernels, so the device cases draw their cages from a small pool of
# meshes (cached per process) and vary everything else: levels, dtypes, input shapes, batches, bad values.

_DEVICE_POOL = ("catmark_cube", "catmark_pyramid", "catmark_hole_test1", "catmark_nonquads", "catmark_pole8",
                "catmark_xord_boundary", "catmark_cube_creases1", "catmark_torus")


def _pool_mesh(rng) -> tuple[Mesh, np.ndarray]:
    return _load_pool(str(rng.choice(_DEVICE_POOL)))


@functools.lru_cache(maxsize=None)
def _load_pool(name: str):
    return ccjax.load_obj(DATA / f"{name}.obj")


@functools.lru_cache(maxsize=None)
def _operator(mesh: Mesh, levels: int, dtype: str | None):
    return ccjax.subdivision_operator(mesh, levels, dtype=dtype)


@functools.lru_cache(maxsize=None)
def _evaluator(mesh: Mesh, dtype: str | None):
    return ccjax.LimitEvaluator(mesh, dtype=dtype)


def _device_input(rng, n_vertices: int):
    """Control points for a device call: numpy or JAX, random dtype, sometimes batched or bad."""
    import jax.numpy as jnp

    points = random_positions(rng, n_vertices, int(rng.choice([3, 3, 1, 2])))
    if rng.random() < 0.2 and isinstance(points, np.ndarray) and points.ndim == 2 and points.dtype == np.float64:
        with np.errstate(over="ignore"):
            points = np.stack([points, 2 * points])  # a batch
    if rng.random() < 0.3 and isinstance(points, np.ndarray) and points.dtype != object:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # JAX's note that float64 is truncated without x64
            points = jnp.asarray(points)
    return points


def case_operator(rng, tmp):
    """`subdivision_operator` applied to random control points: equal to scipy's product in the operator's
    precision, finite for finite input, and its VJP equals `A.T`."""
    import jax

    mesh, _ = _pool_mesh(rng)
    levels = int(rng.choice([0, 1, 1, 2]))
    dtype = pick(rng, [None, None, "float32", "float64", "float16", "int32"])
    op = _operator(mesh, levels, dtype)
    x = _device_input(rng, mesh.n_vertices)
    y = op(x)
    x64 = np.asarray(x, dtype=np.float64)
    precision = float(max(np.finfo(np.asarray(y).dtype).eps, np.finfo(op.dtype).eps)) * 8
    expect(np.asarray(y).shape == x64.shape[:-2] + (op.shape[0], x64.shape[-1]) if x64.ndim > 1
           else np.asarray(y).shape == (op.shape[0],), f"operator output of shape {np.asarray(y).shape}")
    check_finite(y, "operator output")
    a = op.to_scipy()
    if x64.ndim > 2:
        batch = x64.reshape(int(np.prod(x64.shape[:-2])), *x64.shape[-2:])  # (no -1: the size may be 0)
        expected = np.stack([a @ b for b in batch]).reshape(np.asarray(y).shape)
    else:
        expected = a @ x64
    scale = np.abs(x64).max(initial=0.0)
    expect(np.allclose(np.asarray(y, np.float64), expected, rtol=0, atol=precision * max(scale, 1e-300)),
           "operator disagrees with scipy")
    if x64.ndim == 2 and rng.random() < 0.5:
        cotangent = rng.normal(size=np.asarray(y).shape).astype(np.asarray(y).dtype)
        _, pullback = jax.vjp(op, jax.numpy.asarray(x, dtype=np.asarray(y).dtype))
        (grad,) = pullback(cotangent)
        expect(np.allclose(np.asarray(grad, np.float64), a.T @ cotangent.astype(np.float64), rtol=0,
                           atol=precision * np.abs(cotangent).max(initial=0.0) * 4), "operator VJP differs from A.T")


def case_limit(rng, tmp):
    """`LimitEvaluator` at random `(chart, u, v)` (some out of range, NaN or of the wrong kind): finite values,
    and at chart corners the limit positions of the cage's vertices."""
    mesh, positions = _pool_mesh(rng)
    ev = _evaluator(mesh, pick(rng, [None, None, "float32", "float64"]))
    n = int(rng.integers(0, 6))
    chart = rng.integers(0, mesh.n_ptex_faces, size=n)
    u, v = rng.random(n), rng.random(n)
    corner = rng.random() < 0.3
    if corner:
        u, v = np.zeros(n), np.zeros(n)
    if rng.random() < 0.3 and n:
        if rng.random() < 0.4:
            chart[int(rng.integers(0, n))] = pick(rng, [-1, mesh.n_ptex_faces, 2**31 - 1, -(2**62)])
        else:
            target = u if rng.random() < 0.5 else v
            target[int(rng.integers(0, n))] = pick(rng, [np.nan, np.inf, 1.5, -0.0, -1e-300, 1e300, 1.0, 0.0])
    args = [chart, u, v]
    if rng.random() < 0.2:
        args[int(rng.integers(0, 3))] = pick(rng, [chart.astype(float), u.tolist(), v[:-1], None, "0", u[None],
                                                  chart.astype(np.int8), 0.5])
    points = _device_input(rng, mesh.n_vertices) if rng.random() < 0.3 else positions
    derivatives = pick(rng, [0, 1, 1, 2, 3, -1, True, 1.0])
    result = ev.evaluate(points, *args, derivatives=derivatives)
    for name, value in zip(result._fields, result):
        check_finite(value, f"limit {name}")
    if corner and np.asarray(points).ndim == 2 and n and not rng.random() < 0.5:
        face, local = mesh.ptex_faces()
        chart_arr = np.asarray(args[0])
        vertex = mesh.face_verts[mesh.face_offsets[face[chart_arr]] + local[chart_arr]]
        limit = ccjax.limit_operator(mesh, 0).positions(np.asarray(points, np.float64))
        tolerance = 1e-5 * max(np.abs(np.asarray(points, np.float64)).max(), 1e-30)
        expect(np.allclose(np.asarray(result.position, np.float64), np.asarray(limit)[vertex], rtol=0,
                           atol=tolerance), "limit position at a chart corner differs from the vertex's limit")


@functools.lru_cache(maxsize=None)
def _fit_pool(name: str):
    if name == "grid":
        i, j = np.meshgrid(np.arange(4), np.arange(4), indexing="ij")
        vid = lambda a, b: a * 5 + b  # noqa: E731
        faces = np.stack([vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)], -1).reshape(-1, 4)
        gi, gj = np.meshgrid(np.arange(5.0), np.arange(5.0), indexing="ij")
        return Mesh(faces, 25), np.stack([gi, gj, 0 * gi], -1).reshape(-1, 3)
    return ccjax.load_obj(DATA / f"{name}.obj")


def case_fit(rng, tmp):
    """`fit_cage` with random (and bad) targets, methods, options and cages, a few iterations: a finite cage
    and a stated reason, or a ccjax error; NaN targets are named."""
    mesh, cage = _fit_pool(str(rng.choice(["grid", "catmark_cube"])))
    n = int(rng.choice([64, 200]))  # two point counts: the solves compile once per count
    points = cage[rng.integers(0, len(cage), n)] + rng.normal(scale=0.3, size=(n, 3))
    which = int(rng.integers(0, 10))
    if which == 0:
        points[int(rng.integers(0, n))] = pick(rng, [np.nan, np.inf, -np.inf])
    elif which == 1:
        points[:] = points[0]
    elif which == 2:
        points[:, 2] = 0.0
    elif which == 3:
        points *= pick(rng, [1e-8, 1e8])
        cage = cage * (1e-8 if np.abs(points).max() < 1 else 1e8)
    start = random_positions(rng, mesh.n_vertices) if rng.random() < 0.2 else cage
    options = {}
    if rng.random() < 0.5:
        options[pick(rng, ["robust", "robust_scale", "coverage", "solver_steps", "newton_steps"])] = pick(
            rng, ["cauchy", "huber", "bogus", None, 0.0, -1.0, 0.01, 2, 1.5, np.nan])
    method = pick(rng, [ccjax.Lifted, ccjax.ClosestPoint])(**options)
    kwargs = {}
    if rng.random() < 0.3:
        kwargs[pick(rng, ["levels", "max_steps", "tol", "regularization"])] = pick(
            rng, [0, 1, 2, -1, 1.5, np.nan, 0.0, 10.0, {"smoothness": -1.0}, {"bogus": 1}, "x", None])
    kwargs.setdefault("max_steps", int(rng.integers(0, 3)))
    result = ccjax.fit_cage(mesh, start, points, method, progress=False, throw=bool(rng.random() < 0.5), **kwargs)
    check_finite(result.positions, "fitted cage", (mesh.n_vertices, 3))
    expect(bool(result.message) or result.result == ccjax.RESULTS.successful,
           f"a fit that stopped without a reason: {result.result}")
    expect(np.isfinite(result.history.rms).all(), "non-finite history")


def accepted_errors() -> tuple:
    """`ERRORS`, plus `FitError` when the fitting layer imports."""
    try:
        return ERRORS + (ccjax.FitError,)
    except (AttributeError, ImportError):
        return ERRORS


def campaign(device: bool = True, device_share: float = 0.02) -> tuple[dict, dict]:
    """`(cases, weights)` of a run: the host cases evenly, the device cases sharing `device_share`."""
    cases = dict(HOST_CASES)
    weights = {name: HOST_WEIGHTS.get(name, 1.0) for name in HOST_CASES}
    if device and DEVICE_CASES:
        cases.update(DEVICE_CASES)
        share = device_share * sum(weights.values()) / (1.0 - device_share) / len(DEVICE_CASES)
        weights.update({name: share for name in DEVICE_CASES})
    return cases, weights


DEVICE_CASES: dict = {"operator": case_operator, "limit": case_limit, "fit": case_fit}
"""The device cases (JAX operators, evaluators, fits): slower, a small share of every run."""
