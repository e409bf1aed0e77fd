"""The world generator itself (needs Mitsuba 3, the 'truth' extra)."""

import hashlib

import numpy as np
import pytest

from conftest import mitsuba_or_skip

pytestmark = pytest.mark.truth


def test_mitsuba_envmap_follows_our_convention():
    mi = mitsuba_or_skip()
    from ar_relight.core.equirect import pixel_directions
    from ar_relight.world.mitsuba_render import ENV_TO_WORLD, import_mitsuba

    import_mitsuba()
    # Each channel lights up along one world axis: R along +X, G along +Y, B along +Z.
    env = (np.clip(pixel_directions(32), 0, None) + 0.01).astype(np.float32)
    T = mi.ScalarTransform4f
    for axis, up in ((0, (0, 0, 1)), (1, (0, 0, 1)), (2, (1, 0, 0))):
        target = [0.0, 0.0, 0.0]
        target[axis] = 1.0
        scene = mi.load_dict({
            "type": "scene", "integrator": {"type": "path"},
            "env": {"type": "envmap", "bitmap": mi.Bitmap(env), "to_world": T(ENV_TO_WORLD)},
            "sensor": {"type": "perspective", "fov": 5,
                       "to_world": T().look_at(origin=[0, 0, 0], target=target, up=list(up)),
                       "film": {"type": "hdrfilm", "width": 4, "height": 4},
                       "sampler": {"type": "independent", "sample_count": 4}}})
        rgb = np.array(mi.render(scene)).mean(axis=(0, 1))
        assert np.argmax(rgb) == axis and rgb[axis] > 0.9, (axis, rgb)


def _digest(folder):
    h = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h[str(p.relative_to(folder))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return h


def test_small_regeneration_is_deterministic(tmp_path):
    mitsuba_or_skip()
    from ar_relight.core.recording import load_recording
    from ar_relight.world.config import WorldConfig
    from ar_relight.world.generate import make_recording

    digests = []
    for run in ("a", "b"):
        make_recording(WorldConfig.small(seed=3), tmp_path / run / "rec",
                       tmp_path / run / "calibration")
        digests.append(_digest(tmp_path / run))
    assert digests[0].keys() == digests[1].keys()
    differ = [k for k in digests[0] if digests[0][k] != digests[1][k]]
    assert not differ, differ
    rec = load_recording(tmp_path / "a" / "rec")
    assert len(rec.ar_frames) == 12 and len(rec.probe_sequences) == 2
