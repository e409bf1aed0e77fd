import numpy as np
import pytest

from ar_relight.core.errors import InputError
from ar_relight.objects import DEMO_OBJECTS, demo_object
from ar_relight.objects.procedural import _signed_volume

# The paper's table: Bunny 502, Head 15,943, Venus 19,847 vertices.
SIZES = {"sphere_cluster": (450, 600), "cup": (15000, 17000), "torus_knot": (19000, 21000)}


@pytest.mark.parametrize("name", list(DEMO_OBJECTS))
def test_demo_objects(name):
    m = demo_object(name)
    lo, hi = SIZES[name]
    assert lo <= len(m.vertices) <= hi
    assert m.vertices.dtype == np.float32 and m.faces.dtype == np.int32
    assert m.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-7)  # rests on the table
    assert 0.05 < np.ptp(m.vertices, axis=0).max() < 0.2  # fits on the board
    t = m.to_trimesh()
    assert t.is_winding_consistent
    assert t.area_faces.min() > 0  # no degenerate triangles
    # Outward normals: positive enclosed volume.
    assert _signed_volume(m.vertices.astype(float), m.faces) > 0
    # Real self-occlusion: clearly non-convex.
    assert t.volume < 0.8 * t.convex_hull.volume
    # Deterministic.
    np.testing.assert_array_equal(demo_object(name).vertices, m.vertices)


def test_unknown_object_lists_valid_names():
    with pytest.raises(InputError, match="valid names: sphere_cluster, cup, torus_knot"):
        demo_object("bunny")
