"""Shared helpers for the benchmark scripts: timing, tables, test meshes, the Blender oracle."""

import json
import os
import pathlib
import platform
import subprocess
import sys
import tempfile
import time

import jax
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
SCANS = {
    "bunny": "stanford_bunny/bun_zipper.ply",
    "armadillo": "stanford_armadillo/armadillo.obj",
    "nefertiti": "nefertiti/nefertiti-lowres.obj",
    "demosthenes": "demosthenes/demosthenes-low-res.obj",
}
"""The four benchmark scans, relative to `SHARED / "scans"` (Stanford scans: research use, not redistributed)."""
ORACLE_PYTHON = ROOT / ".venv-oracle" / "bin" / "python"


def best_time(fn, *, repeats: int = 5, warmup: int = 1) -> float:
    """Best wall time of `fn()` in seconds (blocking on JAX results)."""
    for _ in range(warmup):
        jax.block_until_ready(fn())
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - start)
    return best


def print_table(title: str, header: list[str], rows: list[list]) -> None:
    cells = [header] + [[_fmt(c) for c in row] for row in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(header))]
    print(f"\n{title}")
    for k, row in enumerate(cells):
        print(" | ".join(cell.rjust(w) for cell, w in zip(row, widths)))
        if k == 0:
            print("-+-".join("-" * w for w in widths))


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)


def machine_line() -> str:
    import scipy

    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}, "
            f"jax {jax.__version__}, numpy {np.__version__}, scipy {scipy.__version__}")


def torus(n: int, m: int, major: float = 2.0, minor: float = 1.0):
    """An `n x m` quad torus: `(faces (n m, 4), positions (n m, 3))`."""
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")

    def vid(a, b):
        return (a % n) * m + (b % m)

    faces = np.stack([vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)], axis=-1).reshape(-1, 4)
    theta, phi = 2 * np.pi * i / n, 2 * np.pi * j / m
    ring = major + minor * np.cos(phi)
    positions = np.stack([ring * np.cos(theta), ring * np.sin(theta), minor * np.sin(phi)], axis=-1)
    return faces, positions.reshape(-1, 3)


def blender_times(positions, faces, levels: int, boundary: str = "edge_only"):
    """`(first_eval_s, update_eval_s)` of Blender's Subdivision Surface (OpenSubdiv), or None without bpy.

    Uses `bpy` in this process when importable, else the oracle venv (`.venv-oracle`) in a subprocess.
    """
    sys.path.insert(0, str(ROOT / "tests" / "reference"))
    try:
        import bpy  # noqa: F401
        import oracle

        first, update, _ = oracle.blender_benchmark(positions, [list(f) for f in faces], levels, boundary=boundary)
        return first, update
    except ImportError:
        pass
    finally:
        sys.path.pop(0)
    if not ORACLE_PYTHON.exists():
        return None
    with tempfile.TemporaryDirectory() as tmp:
        data = pathlib.Path(tmp) / "mesh.npz"
        sizes = np.array([len(f) for f in faces])
        np.savez(data, positions=positions, verts=np.concatenate([np.asarray(f) for f in faces]), sizes=sizes)
        script = (
            "import sys, json, numpy as np; sys.path.insert(0, sys.argv[1]); import oracle\n"
            "d = np.load(sys.argv[2]); faces = np.split(d['verts'], np.cumsum(d['sizes'])[:-1])\n"
            "r = oracle.blender_benchmark(d['positions'], [f.tolist() for f in faces], int(sys.argv[3]), boundary=sys.argv[4])\n"
            "print(json.dumps(r[:2]))\n"
        )
        result = subprocess.run([str(ORACLE_PYTHON), "-c", script, str(ROOT / "tests" / "reference"), str(data),
                                 str(levels), boundary], capture_output=True, text=True)
        if result.returncode != 0:
            return None
        return tuple(json.loads(result.stdout.strip().splitlines()[-1]))
