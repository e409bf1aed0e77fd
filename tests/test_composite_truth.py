"""The composite's error against truth frames (evaluate): metrics on known answers, and
truth folders that do not match their recording refused naming the file."""

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ar_relight.core.errors import InputError
from ar_relight.core.imageio import write_exr, write_image8
from ar_relight.evaluate import (
    TruthFrame,
    error_maps,
    frame_errors,
    load_truth_frames,
    summarise,
)

EXPOSURE = 0.01


def _table():
    """A gamma-2.2 inverse response: level z -> linear signal, clip point 1."""
    z = np.arange(256, dtype=np.float64) / 255
    return np.repeat((z ** 2.2)[:, None], 3, axis=1).astype(np.float32)


def _encode(table, radiance):
    """Nearest levels of radiance through the table (what a camera delivers, noise-free)."""
    x = radiance * EXPOSURE
    out = np.empty(x.shape, np.uint8)
    for c in range(3):
        mid = (table[1:, c] + table[:-1, c]) / 2
        out[..., c] = np.searchsorted(mid, x[..., c])
    return out


def _frame(h=40, w=50):
    """A truth frame: object disc in the middle, a shadow band (ratio 0.6) to its right."""
    yy, xx = np.mgrid[0:h, 0:w]
    cover = (((yy - 20) ** 2 + (xx - 18) ** 2) < 100).astype(np.float32)
    absent = np.full((h, w, 3), 30.0, np.float32)
    ratio = np.ones((h, w, 3), np.float32)
    ratio[10:30, 32:44] = 0.6
    obj = np.array([50.0, 40.0, 20.0], np.float32)
    present = np.where(cover[..., None] > 0, obj, absent * ratio)
    rad = {"radiance": present, "ratio": ratio}
    return TruthFrame(3, (0, 0, w, h), cover, np.zeros((h, w, 3), np.uint8), rad, {}, 0), \
        absent, ratio


def test_a_perfect_composite_has_no_error_but_rounding():
    tf, absent, ratio = _frame()
    table = _table()
    frame8 = _encode(table, absent)
    ours8 = _encode(table, np.where(tf.cover[..., None] > 0, tf.radiance["radiance"],
                                    table[frame8, [0, 1, 2]] / EXPOSURE * ratio))
    row = frame_errors(tf, ours8, frame8, EXPOSURE, table)
    assert row["object_px"] == int((tf.cover > 0).sum()) and row["shadow_px"] == 20 * 12
    # 8-bit rounding through gamma 2.2: a level's step is 2.2/z of the signal. The object
    # (z ~ 186) is rounded once: at most half a step, 0.6 %.
    assert abs(row["object_mean_rel"]) < 0.01 and row["object_rel_rms"] < 0.01
    # The shadow is rounded twice: the frame's half step (z ~ 151: 0.73 %) carried through
    # the ratio, then its own (z ~ 117: 0.94 %): at most 1.7 %.
    assert abs(row["shadow_mean_rel"]) < 0.017 and row["shadow_rel_rms"] < 0.017
    # the bare frame misses the shadow: 1/0.6 - 1 = 67 % too bright there
    assert row["shadow_bare_rel_rms"] == pytest.approx(1 / 0.6 - 1, rel=0.03)
    # Rounding only: every level within half a step of its own and, in the shadow, the
    # frame's half step carried through (0.6^(1/2.2) < 1 of it): under 1 level, >= 48.1 dB.
    assert row["psnr_db"] > 20 * np.log10(255 / 1.0)


def test_a_scaled_object_is_measured_as_that_scale():
    tf, absent, ratio = _frame()
    table = _table()
    frame8 = _encode(table, absent)
    ours8 = _encode(table, np.where(tf.cover[..., None] > 0, 0.9 * tf.radiance["radiance"],
                                    absent * ratio))
    row = frame_errors(tf, ours8, frame8, EXPOSURE, table)
    # -10 % on every object pixel, up to the rounding above (<1 %)
    assert row["object_mean_rel"] == pytest.approx(-0.10, abs=0.01)
    assert row["object_rel_rms"] == pytest.approx(0.10, abs=0.01)
    assert all(v == pytest.approx(-0.10, abs=0.015) for v in row["object_mean_rel_rgb"])
    maps = error_maps(tf, ours8, frame8, EXPOSURE, table)
    obj = tf.cover > 0
    assert np.nanmedian(maps["object_error"]) == pytest.approx(-0.10, abs=0.01)
    assert np.isnan(maps["object_error"][~obj]).all()
    assert np.isnan(maps["shadow_error"][obj]).all()


def test_summary_is_the_median_and_skips_unknowns():
    rows = [{"object_rel_rms": 0.1, "psnr_db": None}, {"object_rel_rms": 0.3},
            {"object_rel_rms": 0.2}]
    s = summarise(rows)
    assert s["frames"] == 3 and s["object_rel_rms"] == pytest.approx(0.2)
    assert s["psnr_db"] is None


def _truth_folder(tmp_path, frame=3, crop=(2, 3, 50, 40), exr_shape=(40, 50)):
    truth = tmp_path / "truth"
    (truth / "composites").mkdir(parents=True)
    cover = np.zeros((60, 80), np.uint8)
    write_image8(truth / "composites/c.png", cover)
    write_image8(truth / "composites/f.png", np.zeros((40, 50, 3), np.uint8))
    write_exr(truth / "composites/r.exr", np.ones((*exr_shape, 3), np.float32))
    meta = {"composites": [{"frame": frame, "file": "composites/f.png",
                            "crop_xywh": list(crop), "object_coverage": "composites/c.png",
                            "shadow_ratio": "composites/c.png",
                            "radiance": "composites/r.exr"}]}
    (truth / "truth.json").write_text(json.dumps(meta))
    return SimpleNamespace(truth=truth, ar_frames=[None] * 10)


def test_a_matching_truth_folder_is_read(tmp_path):
    rec = _truth_folder(tmp_path)
    (tf,) = load_truth_frames(rec, size=(80, 60))
    assert tf.frame == 3 and tf.cover.shape == (40, 50) and tf.radiance["radiance"].shape == \
        (40, 50, 3)


@pytest.mark.parametrize("kw, names", [
    ({"frame": 10}, "truth.json"),
    ({"crop": (40, 30, 50, 40)}, "truth.json"),
    ({"exr_shape": (41, 50)}, "r.exr"),
])
def test_a_truth_folder_not_matching_its_recording_is_refused(tmp_path, kw, names):
    rec = _truth_folder(tmp_path, **kw)
    with pytest.raises(InputError) as e:
        load_truth_frames(rec, size=(80, 60))
    assert names in str(e.value)
    assert "\n" not in str(e.value)


def test_a_missing_render_is_refused_naming_it(tmp_path):
    rec = _truth_folder(tmp_path)
    Path(rec.truth / "composites/r.exr").unlink()
    with pytest.raises(InputError, match=r"r\.exr"):
        load_truth_frames(rec, size=(80, 60))
