"""Fitting control cages to scans: `fit_cage` (lifted and closest-point least squares with optimistix)."""

from ._linear import CGLS as CGLS
from ._linear import Truncated as Truncated
from ._regularizers import Regularization as Regularization
from ._results import RESULTS as RESULTS
from ._results import Correspondences as Correspondences
from ._results import FitError as FitError
from ._results import FitHistory as FitHistory
from ._results import FitResult as FitResult
from ._scan import load_scan as load_scan
from ._scan import sample_surface as sample_surface
from ._solve import fit_cage as fit_cage
