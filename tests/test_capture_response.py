"""Camera response recovery: against the stand-in's true curve, file round trip, errors."""

import numpy as np
import pytest

from ar_relight.capture import (
    RESPONSE_METHODS,
    WELL_EXPOSED,
    InverseResponse,
    make_bracket,
    read_response,
    recover_response,
    write_response,
)
from ar_relight.core.errors import InputError, ParameterError

Z = np.arange(256)
WELL = (Z >= WELL_EXPOSED[0]) & (Z <= WELL_EXPOSED[1])


@pytest.fixture(scope="module")
def true_table(recording):
    return read_response(recording.truth / "response_probe.csv").table


@pytest.fixture(scope="module")
def recovered(probe_brackets):
    return {m: recover_response(probe_brackets["seq_000"], m) for m in RESPONSE_METHODS}


def test_default_recovery_matches_the_true_curve(recovered, true_table):
    r = recovered["debevec"]
    rel = np.abs(r.table[WELL] / true_table[WELL] - 1)
    # Measured on seq_000: median 1.1 %, max 2.5 %. The 3-stop bracket leaves a component of
    # g periodic in ln X (period ln 8) unconstrained but for the smoothness prior, which is
    # what sets the max; the median is the 2 %, the max gets that wiggle on top.
    assert np.median(rel) <= 0.02
    assert rel.max() <= 0.03
    assert np.all(np.diff(r.table[1:], axis=0) > 0)
    assert np.all(r.table[255] == 1.0)
    # The scale (from the clip point) is what the median above checks; above WELL_EXPOSED
    # the fit is capped below the clip point and not trusted (254 is ~2 % off).


def test_default_is_better_than_opencv_on_the_same_samples(recovered, true_table):
    err = {m: np.abs(r.table[WELL] / true_table[WELL] - 1).max() for m, r in recovered.items()}
    # Measured: ours 2.5 %, OpenCV Debevec 13 %, OpenCV Robertson 46 %.
    assert err["debevec"] * 3 < min(err["opencv-debevec"], err["opencv-robertson"])


def test_file_round_trip(recovered, tmp_path):
    r = recovered["debevec"]
    write_response(tmp_path / "resp.csv", r)
    back = read_response(tmp_path / "resp.csv")
    np.testing.assert_array_equal(back.table, r.table)
    assert back.method == "debevec"


def test_bad_response_files_are_named(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("z,r,g,b\n0,0,0,0\n1,0.1,0.1,0.1\n")
    with pytest.raises(InputError, match=r"bad\.csv: expected 256 rows"):
        read_response(p)
    p.write_text("z,r,g,b\n" + "".join(f"{z},{1 - z / 255},{z / 255},{z / 255}\n"
                                       for z in range(256)))
    with pytest.raises(InputError, match="increase strictly"):
        read_response(p)
    p.write_text("z,r,g,b\n0,zero,0,0\n")
    with pytest.raises(InputError, match="line 2: expected numbers"):
        read_response(p)
    with pytest.raises(InputError, match="not found"):
        read_response(tmp_path / "missing.csv")


def test_unknown_method_lists_the_valid_ones(probe_brackets):
    with pytest.raises(ParameterError, match=r"^method: unknown method 'mitsunaga'; valid: "
                                             r"debevec, opencv-debevec, opencv-robertson"):
        recover_response(probe_brackets["seq_000"][:1], "mitsunaga")
    with pytest.raises(ParameterError, match=r"^blur: must be an integer >= 1, got True"):
        recover_response(probe_brackets["seq_000"][:1], blur=True)


def test_a_single_exposure_time_cannot_fix_a_response():
    f = np.full((8, 8, 3), 100, np.uint8)
    b = make_bracket([f, f], [0.01, 0.01])
    with pytest.raises(InputError, match="at least two different exposure times"):
        recover_response([b])


def test_inverse_response_rejects_bad_tables():
    with pytest.raises(InputError, match=r"\(256, 3\)"):
        InverseResponse(np.zeros((10, 3)))


def test_a_source_clipped_in_every_exposure_does_not_break_the_solve():
    """A bare bulb metered for the room reads 255 from the shortest exposure to the longest:
    its flat patches give their radiance no equation. Kept out of the solve, they leave it
    regular; the merge then flags the bulb as a lower bound."""
    from test_capture_merge import CURVE, TIMES, _tiles, expose

    from ar_relight.capture import merge_bracket

    rad = _tiles()
    rad[100:124, 60:84] = 1e6  # X = 125 x full well at 1/8000 s
    b = make_bracket([expose(rad, t) for t in TIMES], TIMES)
    r = recover_response([b])
    assert np.all(np.isfinite(r.table)) and np.all(np.diff(r.table[1:], axis=0) > 0)
    true = CURVE.inverse_table()
    # As for the stand-in's probe (above): the 3-stop wiggle sets the max, 3 %.
    assert np.abs(r.table[WELL] / true[WELL] - 1).max() <= 0.03
    assert min(r.info["unconstraining_samples"]) > 0  # the bulb's samples, left out
    m = merge_bracket(b.frames, b.times, r.table, check_motion=False)
    bulb = (slice(102, 122), slice(62, 82))  # inside the block, away from its edges
    assert np.all(m.clipped[bulb] == 1.0)
    # f^-1(255) / t_min = 1 / t_min, to float32 rounding.
    np.testing.assert_allclose(m.radiance[bulb], 1 / TIMES[0], rtol=2 ** -23)


@pytest.mark.parametrize("seed", [0, 2])
def test_clipped_samples_read_below_255_keep_the_curve_and_its_scale(seed):
    """JPEG decodes some clipped samples at 251..254 (ringing at a clipped plateau's edge, and
    the plateau passes the flatness test). Read as unclipped they pull the curve's top up in
    the solve and move the clip point the scale is fixed at. A shorter exposure proves them
    clipped: kept out of the solve and labelled clipped, the curve is as good as without."""
    from test_capture_merge import CURVE, TIMES, _tiles, expose

    rad = _tiles(seed=seed)
    rng = np.random.default_rng(seed)
    frames = []
    for t in TIMES:
        f = expose(rad, t)
        # One clipped tile in five reads 253 throughout (flat, so it is sampled).
        ring = (f[::8, ::8] == 255) & (rng.random(f[::8, ::8].shape) < 0.2)
        f[np.repeat(np.repeat(ring, 8, 0), 8, 1)] = 253
        frames.append(f)
    r = recover_response([make_bracket(frames, TIMES)])
    true = CURVE.inverse_table()
    rel = np.abs(r.table[WELL] / true[WELL] - 1)
    print(f"seed {seed}: max {rel.max():.2%}, median {np.median(rel):.2%}, proved clipped "
          f"{r.info['proved_clipped_samples']}")
    # Measured over seeds 0-3: max 1.7-2.7 % (the same bracket unaltered: 2.1-2.8 %); read as
    # unclipped they gave 9.5-13.6 %. 3 %: the 3-stop wiggle, as for the clean bracket above.
    assert rel.max() <= 0.03
    assert min(r.info["proved_clipped_samples"]) > 0
