"""Writes tests/data/crane_refined.npz: the vertices of Keenan Crane's published quad meshes.

Run from the repository root with `../shared/data` present: `python tests/reference/make_crane_fixture.py`.
Spot and Bob are 2 Catmull-Clark levels of their cages, Blub 3.
"""

import pathlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
CRANE = ROOT.parent / "shared" / "data" / "crane"
MESHES = {
    "spot": ("spot/spot_quadrangulated.obj", 2),
    "blub": ("blub/blub_quadrangulated.obj", 3),
    "bob": ("bob/bob_quad.obj", 2),
}


def read_vertices(path: pathlib.Path) -> np.ndarray:
    rows = [line.split()[1:4] for line in path.read_text().splitlines() if line.startswith("v ")]
    return np.asarray(rows, dtype=np.float64)


def main() -> None:
    arrays = {}
    for name, (relative, levels) in MESHES.items():
        arrays[f"{name}_points"] = read_vertices(CRANE / relative)
        arrays[f"{name}_levels"] = np.int64(levels)
    np.savez_compressed(ROOT / "tests" / "data" / "crane_refined.npz", **arrays)


if __name__ == "__main__":
    main()
