"""`cage_from_scan`: a starting cage from a scan given as a file, a trimesh or points (host only).

The geometry lives in the fitting layer (`ccjax/_fit/cage_from_scan.py`); this layer only turns the many
forms of a scan into points and, when there is one, the scan's triangle mesh (files through `load_scan`).
"""

import os

import numpy as np
from jaxtyping import Float

from .._fit.cage_from_scan import cage_on_surface, check_cage_options, scan_surface
from .._topology.mesh import Mesh
from ._scan import BUNDLED_SCANS, bundled_scan, load_scan

__all__ = ["cage_from_scan", "scan_points_and_surface"]


def cage_from_scan(
    scan,
    n_faces: int = 1000,
    *,
    close_holes: bool = True,
    max_hole: float = 0.25,
    method: str = "quads",
    fit_limit: bool = True,
) -> tuple[Mesh, Float[np.ndarray, "n_vertices 3"]]:
    """A quad control cage whose shape, genus and boundaries follow a scan: a starting cage for `fit_cage`.

    The scan's surface (a point cloud is reconstructed first: screened Poisson, cut back to the points) is
    cleaned, its holes closed, remeshed into about `n_faces` quads by Instant Meshes, and the cage is moved so
    that its Catmull-Clark *limit* surface, not the cage, lies on the scan. With `method="quads"` and
    `fit_limit=True`, five candidates are built and placed (Instant Meshes with three settings; an adaptive
    cage: 80% of the faces, then its worst-placed faces split to the same vertex budget, which leaves a few
    pentagons; and a mixed cage: quadric decimation to as many faces, its triangles paired into quads), each
    creased along the scan's sharp features, and the one whose limit surface is closest to the scan is returned
    (the mixed cage only when it is more than 10% closer: `MIXED_PENALTY`). `docs/cages.md` has the measurements behind these choices.

    **Arguments:**

    - `scan`: a path (any format of `load_scan`: a mesh, or a point cloud such as a PLY/XYZ without faces),
      a `trimesh.Trimesh`, an `(n, 3)` array of points, or a `(points, trimesh or None)` pair as returned by
      `load_scan`.
    - `n_faces`: the number of cage faces wanted (the cage has about that many, within about 10%; a closed
      quad cage has about as many vertices as faces). At least 8, and at least `9 g` for a scan of genus `g`.
    - `close_holes`: `True` closes the scan's holes: each boundary loop whose filling (a fan from the loop's
      centroid) has at most `max_hole` of the area of its connected component; larger loops are the outline of an open scan (a
      range image, a bust cut off at the neck) and stay open. `False` keeps every boundary, so the cage's
      boundaries follow the scan's.
    - `max_hole`: see `close_holes` (a fraction in `[0, 1]`).
    - `method`: `"quads"` (the closest of the candidates above, the default), `"mixed"` (only the mixed cage:
      about `n_faces` faces, quads and the triangles left unpaired), `"qem-quads"` (quadric decimation then
      one Catmull-Clark split: all quads) or `"qem"` (a triangle cage by quadric decimation, with `n_faces`
      triangles).
    - `fit_limit`: move the cage so that its limit surface lies on the scan (default); `False` leaves the
      cage's vertices on the scan, whose limit surface then lies inside it.

    **Returns:** `(mesh, positions (n_vertices, 3))`: a manifold, consistently oriented cage (outward for
    closed scans) with the scan's components, genus and boundary loops, validated by `Mesh`; all quads, but
    for the pentagons around split faces when the adaptive candidate is the closest, and the unpaired triangles
    (about a quarter of the faces) when the mixed cage is.

    **Behaviour on bad input:** `InputError` for no points, NaN or Inf coordinates, too few points (64) or
    collinear points for a point cloud, a mesh with no usable faces, `n_faces` too small (below 8, or below
    `9 g` for genus `g`), or no valid cage (the message lists what each remeshing try gave). A point cloud
    needs `pip install 'ccjax[points]'` (an `ImportError` says so).
    A scan of several connected components keeps those with at least 2% of its area (a `UserWarning` says
    how much was dropped when it is more than 1%); the cage then has as many components. Faces on non-manifold edges and around non-manifold vertices of
    the scan are dropped and the gaps closed like holes. Handles too small for the cage (smaller than its
    faces) are closed with a `UserWarning`, and so are holes too small for it when `close_holes=False`.
    """
    points, surface = scan_points_and_surface(scan)
    check_cage_options(n_faces, method, max_hole)
    surface, _ = scan_surface(points, surface, close_holes=close_holes, max_hole=max_hole)
    return cage_on_surface(surface, n_faces, method=method, fit_limit=fit_limit)


def scan_points_and_surface(scan) -> tuple[Float[np.ndarray, "n 3"], "trimesh.Trimesh | None"]:
    """`(points (n, 3), trimesh or None)` of a scan given as a path, a bundled scan's name, a trimesh, points or
    a `(points, trimesh or None)` pair."""
    import trimesh

    if isinstance(scan, str) and not os.path.exists(scan) and scan in BUNDLED_SCANS:
        return bundled_scan(scan)

    if isinstance(scan, (str, os.PathLike)):
        return load_scan(scan)
    if isinstance(scan, trimesh.Trimesh):
        has_faces = len(scan.faces) > 0
        return np.asarray(scan.vertices, dtype=np.float64), scan if has_faces else None
    if isinstance(scan, trimesh.PointCloud):
        return np.asarray(scan.vertices, dtype=np.float64), None
    if isinstance(scan, tuple) and len(scan) == 2 and (scan[1] is None or isinstance(scan[1], trimesh.Trimesh)):
        return scan
    return scan, None
