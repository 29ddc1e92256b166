"""Fitting control cages to scans: `fit_cage` (lifted and closest-point least squares with optimistix)."""

from ._cages import enclosing_sphere_cage as enclosing_sphere_cage
from ._cages import sphere_cage as sphere_cage
from ._linear import CGLS as CGLS
from ._linear import SchurCG as SchurCG
from ._linear import Truncated as Truncated
from ._metrics import SurfaceDistance as SurfaceDistance
from ._metrics import limit_surface_mesh as limit_surface_mesh
from ._metrics import surface_distance as surface_distance
from ._regularizers import Regularization as Regularization
from ._results import RESULTS as RESULTS
from ._results import Correspondences as Correspondences
from ._results import FitError as FitError
from ._results import FitHistory as FitHistory
from ._results import FitResult as FitResult
from ._scan import bundled_scan as bundled_scan
from ._scan import load_scan as load_scan
from ._scan import sample_surface as sample_surface
from ._solve import fit_cage as fit_cage
