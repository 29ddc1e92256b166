"""ccjax: differentiable Catmull-Clark subdivision surfaces for JAX.

The host layers (topology, refinement, Ptex charts, limit masks, I/O; numpy and scipy only) are imported
with the package. The device layers (JAX operators, limit evaluation, fitting) are imported on first use of
one of their names, so `import ccjax` and host-only work never import JAX. See `docs/architecture.md`.
"""

import importlib
from types import ModuleType
from typing import TYPE_CHECKING

from ._errors import InputError as InputError
from ._errors import TopologyError as TopologyError
from ._errors import TopologyErrorCode as TopologyErrorCode
from ._fit.cages import enclosing_sphere_cage as enclosing_sphere_cage
from ._fit.cages import sphere_cage as sphere_cage
from ._fit.metrics import SurfaceDistance as SurfaceDistance
from ._fit.metrics import limit_surface_mesh as limit_surface_mesh
from ._fit.metrics import surface_distance as surface_distance
from ._fit.regularizers import Regularization as Regularization
from ._inputs import check_positions as check_positions
from ._memory import reuse_freed_memory as reuse_freed_memory
from ._refinement.hierarchy import Hierarchy as Hierarchy
from ._refinement.hierarchy import hierarchy as hierarchy
from ._refinement.hierarchy import subdivide as subdivide
from ._refinement.refine import refine as refine
from ._topology.mesh import Mesh as Mesh
from .io import BUNDLED_CAGES as BUNDLED_CAGES
from .io import BUNDLED_SCANS as BUNDLED_SCANS
from .io import ObjParseError as ObjParseError
from .io import bundled_cage as bundled_cage
from .io import bundled_scan as bundled_scan
from .io import cage_from_scan as cage_from_scan
from .io import from_trimesh as from_trimesh
from .io import load_obj as load_obj
from .io import load_scan as load_scan
from .io import plot_fit as plot_fit
from .io import sample_surface as sample_surface
from .io import save_obj as save_obj
from .io import to_trimesh as to_trimesh

if TYPE_CHECKING:
    from ._layers.geometry import Curvature as Curvature
    from ._layers.geometry import curvature as curvature
    from ._layers.geometry import enclosed_volume as enclosed_volume
    from ._layers.geometry import face_normals as face_normals
    from ._layers.geometry import laplacian_energy as laplacian_energy
    from ._layers.geometry import surface_area as surface_area
    from ._layers.geometry import vertex_normals as vertex_normals
    from ._layers.limit_surface import LimitSurface as LimitSurface
    from ._layers.limit_surface import SurfaceSamples as SurfaceSamples
    from ._layers.sharding import batch_map as batch_map
    from ._layers.sharding import batch_mesh as batch_mesh
    from ._layers.sharding import shard_batch as shard_batch
    from ._layers.subdivide import Subdivide as Subdivide
    from ._fit.cgls import CGLS as CGLS
    from ._fit.closest_point import ClosestPoint as ClosestPoint
    from ._fit.fit import fit_cage as fit_cage
    from ._scan_fit import fit_scan as fit_scan
    from ._fit.lifted import Lifted as Lifted
    from ._fit.results import RESULTS as RESULTS
    from ._fit.results import Correspondences as Correspondences
    from ._fit.results import FitError as FitError
    from ._fit.results import FitHistory as FitHistory
    from ._fit.results import FitResult as FitResult
    from ._fit.schur import SchurCG as SchurCG
    from ._limit.evaluator import LimitEvaluator as LimitEvaluator
    from ._limit.evaluator import LimitFirstDerivatives as LimitFirstDerivatives
    from ._limit.evaluator import LimitPosition as LimitPosition
    from ._limit.evaluator import LimitSecondDerivatives as LimitSecondDerivatives
    from ._limit.limit_operator import LimitOperator as LimitOperator
    from ._limit.limit_operator import limit_operator as limit_operator
    from ._limit.project import Projection as Projection
    from ._limit.project import project as project
    from ._operators.stencil import StencilOperator as StencilOperator
    from ._operators.subdivision import SubdivisionOperator as SubdivisionOperator
    from ._operators.subdivision import subdivision_operator as subdivision_operator

# Public names of the device layers: `name -> (module, attribute)`, imported on first access.
_DEVICE_NAMES = {
    "StencilOperator": ("._operators.stencil", "StencilOperator"),
    "SubdivisionOperator": ("._operators.subdivision", "SubdivisionOperator"),
    "subdivision_operator": ("._operators.subdivision", "subdivision_operator"),
    "LimitEvaluator": ("._limit.evaluator", "LimitEvaluator"),
    "LimitPosition": ("._limit.evaluator", "LimitPosition"),
    "LimitFirstDerivatives": ("._limit.evaluator", "LimitFirstDerivatives"),
    "LimitSecondDerivatives": ("._limit.evaluator", "LimitSecondDerivatives"),
    "LimitOperator": ("._limit.limit_operator", "LimitOperator"),
    "limit_operator": ("._limit.limit_operator", "limit_operator"),
    "project": ("._limit.project", "project"),
    "Projection": ("._limit.project", "Projection"),
    "Subdivide": ("._layers.subdivide", "Subdivide"),
    "LimitSurface": ("._layers.limit_surface", "LimitSurface"),
    "SurfaceSamples": ("._layers.limit_surface", "SurfaceSamples"),
    "face_normals": ("._layers.geometry", "face_normals"),
    "vertex_normals": ("._layers.geometry", "vertex_normals"),
    "surface_area": ("._layers.geometry", "surface_area"),
    "enclosed_volume": ("._layers.geometry", "enclosed_volume"),
    "laplacian_energy": ("._layers.geometry", "laplacian_energy"),
    "curvature": ("._layers.geometry", "curvature"),
    "Curvature": ("._layers.geometry", "Curvature"),
    "batch_mesh": ("._layers.sharding", "batch_mesh"),
    "shard_batch": ("._layers.sharding", "shard_batch"),
    "batch_map": ("._layers.sharding", "batch_map"),
    "fit_cage": ("._fit.fit", "fit_cage"),
    "fit_scan": ("._scan_fit", "fit_scan"),
    "Lifted": ("._fit.lifted", "Lifted"),
    "ClosestPoint": ("._fit.closest_point", "ClosestPoint"),
    "FitResult": ("._fit.results", "FitResult"),
    "FitHistory": ("._fit.results", "FitHistory"),
    "FitError": ("._fit.results", "FitError"),
    "Correspondences": ("._fit.results", "Correspondences"),
    "RESULTS": ("._fit.results", "RESULTS"),
    "CGLS": ("._fit.cgls", "CGLS"),
    "SchurCG": ("._fit.schur", "SchurCG"),
}


def __getattr__(name: str):
    if name in _DEVICE_NAMES:
        module, attribute = _DEVICE_NAMES[name]
        value = getattr(importlib.import_module(module, __name__), attribute)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'ccjax' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)


__all__ = sorted(
    [name for name, value in globals().items() if not name.startswith("_") and not isinstance(value, ModuleType)
     and name not in ("ModuleType", "TYPE_CHECKING")]
    + list(_DEVICE_NAMES)
)

__version__ = "0.1.0"
