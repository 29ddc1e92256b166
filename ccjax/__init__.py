"""ccjax: differentiable Catmull-Clark subdivision surfaces for JAX."""

from ._errors import InputError as InputError
from ._errors import TopologyError as TopologyError
from ._errors import TopologyErrorCode as TopologyErrorCode
from ._mesh import Mesh as Mesh
from ._obj import ObjParseError as ObjParseError
from ._obj import load_obj as load_obj
from ._obj import save_obj as save_obj
from ._operator import StencilOperator as StencilOperator
from ._operator import SubdivisionOperator as SubdivisionOperator
from ._operator import check_positions as check_positions
from ._operator import subdivide as subdivide
from ._operator import subdivision_operator as subdivision_operator
from ._refine import refine as refine
from ._trimesh import to_trimesh as to_trimesh
from ._data import bundled_cage as bundled_cage
from ._limit import LimitEvaluator as LimitEvaluator, LimitOperator as LimitOperator, limit_operator as limit_operator
from ._fit import fit_cage as fit_cage, FitResult as FitResult, FitHistory as FitHistory, FitError as FitError
from ._fit import Correspondences as Correspondences, Regularization as Regularization, RESULTS as FIT_RESULTS
from ._fit import load_scan as load_scan, bundled_scan as bundled_scan, sample_surface as sample_surface
from ._fit import surface_distance as surface_distance, SurfaceDistance as SurfaceDistance
from ._fit import limit_surface_mesh as limit_surface_mesh, sphere_cage as sphere_cage
from ._fit import enclosing_sphere_cage as enclosing_sphere_cage, CGLS as CGLS, SchurCG as SchurCG

__version__ = "0.1.0"
