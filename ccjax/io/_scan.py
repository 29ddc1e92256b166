"""Target scans: loading point clouds and meshes (PLY, OBJ, OFF, STL, XYZ, NPY/NPZ) and sampling them."""

import os

import numpy as np
from jaxtyping import Float

from .._errors import InputError, list_some
from .._inputs import check_points
from ._bundled import bundled_path

__all__ = ["BUNDLED_SCANS", "SCAN_FORMATS", "bundled_scan", "load_scan", "sample_surface"]

_SCAN_FILES = {"spot-points": "spot_points.npz", "spot": "spot_points.npz"}
BUNDLED_SCANS = tuple(sorted(_SCAN_FILES))
"""Names accepted by `bundled_scan` (and by the CLI in place of a scan file)."""

SCAN_FORMATS = (".ply", ".obj", ".off", ".stl", ".glb", ".xyz", ".txt", ".pts", ".npy", ".npz")
_POINT_FORMATS = (".xyz", ".txt", ".pts")
_MERGE_LIMIT = 1e10


def load_scan(path: str | os.PathLike, *, n_points: int | None = None, seed: int = 0) -> tuple[Float[np.ndarray, "n 3"], "trimesh.Trimesh | None"]:
    """Reads a scan: the target points and, when the file has faces, the scan's triangle mesh.

    **Arguments:**

    - `path`: a `.ply`, `.obj`, `.off`, `.stl` or `.glb` file (a mesh or a point cloud, read with trimesh), an
      `.xyz`/`.txt`/`.pts` text file (one `x y z [...]` per line; extra columns such as normals are ignored),
      or a `.npy`/`.npz` array of shape `(n, 3)` (key `points` in an `.npz`, optionally with the scan's
      triangle mesh as `vertices` and `faces`).
    - `n_points`: if given and the scan is a mesh, sample this many points uniformly on its surface
      (seeded by `seed`); a point cloud is subsampled to at most `n_points`. Without it the points are the
      vertices of the file.

    **Returns:** `(points (n, 3) float64, trimesh.Trimesh or None)`.

    Raises `FileNotFoundError`, `InputError` for unreadable or empty files and NaN coordinates.
    """
    if n_points is not None:
        _check_count(n_points)
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no such file: {path}")
    if os.path.isdir(path):
        raise IsADirectoryError(f"{path} is a directory, not a scan file")
    ext = os.path.splitext(path)[1].lower()
    if ext not in SCAN_FORMATS:
        raise InputError(f"{path}: unsupported scan format {ext or '(none)'!r}; use one of {', '.join(SCAN_FORMATS)}")
    surface = None
    if ext in _POINT_FORMATS:
        points = _read_xyz(path)
    elif ext in (".npy", ".npz"):
        points, surface = _read_numpy(path)
    else:
        points, surface = _read_trimesh(path, ext)
    points = check_points(points, name=path)
    rng = np.random.default_rng(seed)
    if n_points is not None:
        if surface is not None:
            points = sample_surface(surface, n_points, seed=seed)
        elif n_points < len(points):
            points = points[np.sort(rng.choice(len(points), n_points, replace=False))]
    return points, surface


def sample_surface(surface: "trimesh.Trimesh", n_points: int, *, seed: int = 0) -> Float[np.ndarray, "n_points 3"]:
    """`(n_points, 3)` points uniformly distributed (by area) on a `trimesh.Trimesh`, reproducibly.

    Raises `InputError` for a surface without area (no faces, or only degenerate ones) or a bad `n_points`.
    """
    import trimesh

    _check_count(n_points)
    with np.errstate(over="ignore", invalid="ignore"):  # coordinates near 1e300 overflow the areas
        area = np.asarray(surface.area_faces, dtype=np.float64) if len(surface.faces) else np.zeros(0)
        total = float(area.sum())
    if not np.isfinite(total):
        raise InputError(f"cannot sample a surface whose area overflows float64 (coordinates up to "
                         f"{np.abs(surface.vertices).max():.3g}): rescale it")
    if not total > 0:
        raise InputError(f"cannot sample a surface without area ({len(surface.faces)} faces, total area {total:g})")
    points, _ = trimesh.sample.sample_surface(surface, int(n_points), seed=seed)
    return np.asarray(points, dtype=np.float64)


def _check_count(n_points) -> None:
    if isinstance(n_points, (bool, np.bool_)) or not isinstance(n_points, (int, np.integer)) or n_points < 1:
        raise InputError(f"n_points must be a positive integer, got {n_points!r}")


def _read_xyz(path: str) -> np.ndarray:
    try:
        with open(path, encoding="utf-8", errors="replace") as handle:
            rows = [line.split() for line in handle if line.strip() and not line.lstrip().startswith(("#", "//"))]
    except UnicodeDecodeError as error:  # pragma: no cover - errors="replace" avoids it
        raise InputError(f"{path}: not a text point file ({error})") from None
    if not rows:
        return np.zeros((0, 3))
    short = [i for i, row in enumerate(rows) if len(row) < 3]
    if short:
        raise InputError(f"{path}: lines with fewer than 3 numbers (data rows {list_some(short)})")
    try:
        return np.array([[float(x) for x in row[:3]] for row in rows], dtype=np.float64)
    except ValueError as error:
        raise InputError(f"{path}: unreadable number in point file ({error})") from None


def _read_numpy(path: str) -> np.ndarray:
    try:
        data = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as error:
        raise InputError(f"{path}: not a readable numpy file ({error})") from None
    if isinstance(data, np.lib.npyio.NpzFile):
        if "points" not in data.files:
            raise InputError(f"{path}: an .npz scan needs a 'points' array; it has {data.files}")
        surface = None
        if "vertices" in data.files and "faces" in data.files:
            import trimesh

            vertices = check_points(data["vertices"], name=f"{path}: vertices")
            faces = np.asarray(data["faces"])
            if (faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer)
                    or (faces.size and (faces.min() < 0 or faces.max() >= len(vertices)))):
                raise InputError(f"{path}: 'faces' must be an (m, 3) int array of indices into 'vertices' "
                                 f"({len(vertices)} of them), got shape {faces.shape} and dtype {faces.dtype}")
            surface = trimesh.Trimesh(vertices, faces, process=False)
        return data["points"], surface
    return data, None


def bundled_scan(name: str = "spot") -> tuple[Float[np.ndarray, "n 3"], "trimesh.Trimesh | None"]:
    """`(points (n, 3), trimesh.Trimesh)` of a bundled scan: `"spot"` (20,000 points on Crane's Spot)."""

    if name not in _SCAN_FILES:
        raise InputError(f"unknown bundled scan {name!r}; available: {list(BUNDLED_SCANS)}")
    return load_scan(bundled_path(_SCAN_FILES[name]))


def _read_trimesh(path: str, ext: str):
    import trimesh

    try:
        loaded = trimesh.load(path, process=False, force=None)
    except Exception as error:  # noqa: BLE001 - trimesh raises many types for bad files
        raise InputError(f"{path}: cannot read {ext} file ({type(error).__name__}: {error})") from None
    if isinstance(loaded, trimesh.Scene):
        geometries = list(loaded.geometry.values())
        if not geometries:
            return np.zeros((0, 3)), None
        loaded = trimesh.util.concatenate(geometries) if len(geometries) > 1 else geometries[0]
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise InputError(f"{path}: the {ext} file holds vertices of shape {vertices.shape}, not (n, 3)")
    faces = getattr(loaded, "faces", None)
    if isinstance(loaded, trimesh.Trimesh) and faces is not None and len(faces):
        check_points(vertices, name=path)  # NaN before trimesh merges vertices
        # trimesh merges vertices by hashing coordinates as int64 at 1e-8: beyond ~1e10 that overflows, so
        # scans that large are kept as read.
        merge = bool(np.abs(vertices).max() < _MERGE_LIMIT)
        surface = trimesh.Trimesh(vertices=vertices, faces=np.asarray(faces), process=merge)
        return np.asarray(surface.vertices, dtype=np.float64), surface
    return vertices, None
