"""Reading and writing: OBJ cages with OpenSubdiv tags, trimesh interop, scans, bundled data, pictures.

Host only (numpy, trimesh, matplotlib when plotting); importing `ccjax.io` does not import JAX.
"""

from ._bundled import BUNDLED_CAGES as BUNDLED_CAGES
from ._bundled import bundled_cage as bundled_cage
from ._obj import ObjParseError as ObjParseError
from ._obj import load_obj as load_obj
from ._obj import save_obj as save_obj
from ._plot import plot_fit as plot_fit
from ._scan import BUNDLED_SCANS as BUNDLED_SCANS
from ._scan import bundled_scan as bundled_scan
from ._scan import load_scan as load_scan
from ._scan import sample_surface as sample_surface
from ._scan_cage import cage_from_scan as cage_from_scan
from ._trimesh import from_trimesh as from_trimesh
from ._trimesh import to_trimesh as to_trimesh
