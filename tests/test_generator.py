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


def test_the_probe_sees_the_table_the_path_tracer_renders():
    """The probe's table (world.tabletop: albedo / pi x the map's E_up, the board's print) and
    the table Mitsuba renders for the AR camera are one surface: their radiance at the
    camera scale's points agrees to well within the composite's 1.5 % mean target, since
    that scale is measured on them (Mitsuba's envmap is bilinear, the map's E_up a pixel sum:
    0.4-0.5 % apart at the bundled worlds' 256 rows)."""
    mitsuba_or_skip()
    from dataclasses import replace

    from ar_relight.pipeline.camera_scale import shared_points
    from ar_relight.world.config_file import load_world
    from ar_relight.world.generate import _renderers, world_setup
    from ar_relight.world.geometry import project

    cfg = load_world("default")
    cfg = replace(cfg, spp=64, ar_camera=cfg.ar_camera.scaled(0.5), n_frames=2,
                  change_frame=1, occluder_frames=(0, 0), away_frames=(0, 0),
                  ar_exposure_steps=())
    w = world_setup(cfg)
    renderers = _renderers(cfg, w)
    try:
        cam, pose = cfg.ar_camera, w["poses"][0]
        rad = renderers[0].render(pose, cam, 1)
    finally:
        for r in renderers:
            r.close()
    pts = shared_points(cfg.board)
    px = project(pts, pose, cam.K, cam.dist)
    ok = np.all((px > 2) & (px < [cam.width - 3, cam.height - 3]), axis=1)
    ij = np.rint(px[ok]).astype(int)
    seen = np.mean([rad[ij[:, 1] + dy, ij[:, 0] + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)],
                   axis=0)
    ratio = np.median(seen / w["tables"][0].radiance(pts[ok]), axis=0)
    assert ok.sum() > 200 and np.all(np.abs(ratio - 1) < 0.015), ratio
