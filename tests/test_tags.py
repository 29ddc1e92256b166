"""Tags: creases, corners, holes and options, in every accepted form, and bad tags named."""

import numpy as np
import pytest

import ccjax
from ccjax import Mesh, TopologyError, TopologyErrorCode
from helpers import CUBE, raises_topology, shape

_raises = raises_topology


def test_crease_on_missing_edge_is_named():
    error = _raises(TopologyErrorCode.BAD_TAG, CUBE, edge_sharpness={(0, 5): 1.0}, match=r"\(0, 5\)")
    np.testing.assert_array_equal(error.indices, [[0, 5]])


def test_negative_sharpness_and_bad_hole_and_corner():
    _raises(TopologyErrorCode.BAD_TAG, CUBE, edge_sharpness={(0, 1): -1.0}, match="sharpness must be finite")
    _raises(TopologyErrorCode.BAD_TAG, CUBE, holes=[6], match=r"hole names face indices outside \[0, 6\): 6")
    _raises(TopologyErrorCode.BAD_TAG, CUBE, vertex_sharpness={9: 1.0}, match="corner names vertex")


def test_bad_options():
    with pytest.raises(ValueError, match="boundary must be one of"):
        Mesh(CUBE, boundary="sharp")
    with pytest.raises(ValueError, match="crease_method"):
        Mesh(CUBE, crease_method="fast")


def test_tags_are_stored_per_edge_and_vertex():
    mesh = Mesh(CUBE, edge_sharpness={(1, 0): 2.5}, vertex_sharpness={3: 1.0}, holes=[2])
    edge = mesh.edge_index([[0, 1]])[0]
    assert mesh.edge_sharpness[edge] == 2.5 and mesh.edge_sharpness.sum() == 2.5
    assert mesh.vertex_sharpness[3] == 1.0 and mesh.holes[2] and mesh.holes.sum() == 1
    assert mesh.edge_index([[0, 5]])[0] == -1


def test_tags_in_every_form_give_the_same_mesh():
    by_dict = Mesh(CUBE, edge_sharpness={(0, 1): 2.0, (1, 3): 1.0}, vertex_sharpness={2: 3.0}, holes=[1])
    by_pairs = Mesh(CUBE, edge_sharpness=([[1, 0], [3, 1]], [2.0, 1.0]), vertex_sharpness=([2], 3.0),
                    holes=np.array([False, True, False, False, False, False]))
    dense = Mesh(CUBE, edge_sharpness=by_dict.edge_sharpness, vertex_sharpness=by_dict.vertex_sharpness, holes=(1,))
    assert by_dict == by_pairs == dense
    repeated = Mesh(CUBE, edge_sharpness=([[0, 1], [1, 0]], [1.0, 2.0]))
    assert repeated.edge_sharpness.max() == 2.0  # a repeated pair keeps the largest value


def test_bad_tag_indices_and_values_are_named():
    for tags in [
        dict(edge_sharpness={(0, 2**64): 2.7}),
        dict(edge_sharpness={(0, 2**63): 2.7}),
        dict(vertex_sharpness={2**64: 1.0}),
        dict(holes=[2**64]),
        dict(holes=[0.5]),
        dict(edge_sharpness={(0, 1): "sharp"}),
        dict(edge_sharpness=([[0, 1], [1, 3]], [1.0, 2.0, 3.0])),
        dict(edge_sharpness=([0, 1, 3], 1.0)),
        dict(vertex_sharpness={0: float("nan")}),
    ]:
        with pytest.raises(TopologyError) as info:
            Mesh(CUBE, **tags)
        assert info.value.code is TopologyErrorCode.BAD_TAG, tags
    with pytest.raises(ValueError, match=r"edge_sharpness array must have shape \(n_edges,\) = \(12,\)"):
        Mesh(CUBE, edge_sharpness=np.zeros(5))
    with pytest.raises(ValueError, match=r"holes mask must have shape"):
        Mesh(CUBE, holes=np.zeros(3, bool))


def test_tag_forms_that_used_to_be_dropped_or_misread():
    with pytest.raises(TopologyError, match="corners must name single vertices"):
        Mesh(CUBE, vertex_sharpness={(): 1.0})  # was silently ignored
    with pytest.raises(TopologyError, match="corners must name single vertices"):
        Mesh(CUBE, vertex_sharpness=([[0, 1]], 1.0))
    mask = [False, True, False, False, False, True]
    assert Mesh(CUBE, holes=mask) == Mesh(CUBE, holes=[1, 5])  # a list of bools is a mask, not indices 0 and 1
    with pytest.raises(TopologyError, match="holes mask must have shape"):
        Mesh(CUBE, holes=[True, False])
    assert Mesh(CUBE, vertex_sharpness={0: -0.0}) == Mesh(CUBE)  # -0.0 is no sharpness, and hashes as such
    assert Mesh(CUBE, edge_sharpness=-0.0 * np.ones(12)) == Mesh(CUBE)
    for options in (dict(boundary=None), dict(crease_method="edge_only"), dict(triangle_rule=1)):
        with pytest.raises(ccjax.InputError, match="must be one of"):
            Mesh(CUBE, **options)
