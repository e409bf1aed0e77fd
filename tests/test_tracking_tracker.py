"""The tracker on the bundled recording and through a loss: tracked, held, lost, re-acquired."""

import math

import numpy as np
import pytest

from ar_relight.core.errors import InputError
from ar_relight.tracking.pose import rotation_error_deg, translation_error_m
from ar_relight.tracking.tracker import MAX_RMS_PX, STATUSES, Tracker


@pytest.fixture(scope="module")
def run(recording, frames, calib):
    """The default tracker (filter on) over the whole recording: list of TrackState."""
    tracker = Tracker(recording.board, calib)
    return [tracker.update(img, fr.timestamp_s)
            for img, fr in zip(frames, recording.ar_frames, strict=True)]


def test_tracks_the_recording(run, truth):
    """Filtered poses against the truth, every frame.

    Bounds: median 0.5 degree and 2 mm, as for raw poses; the filter's lag adds to the
    ~0.08 degree / 0.8 mm raw error: the camera turns at 0.2-0.45 rad/s, so a 6 ms lag is
    ~0.15 degree. Frames 122-146 swing the camera away at up to 3 rad/s with part of the board
    out of view: there a pose must be right to 2 degrees (lag at 3 rad/s: ~0.5-1 degree) or
    withheld ('held' one frame or 'lost'); no pose anywhere is more than 3 degrees off (a
    one-frame hold while turning at 0.45 rad/s is ~1 degree behind).
    """
    T_true = np.asarray(truth["ar_poses_T_cam_world"])
    status = [s.status for s in run]
    assert set(status) <= set(STATUSES)
    rot = np.array([rotation_error_deg(s.T_cam_world, T_true[i]) if s.T_cam_world is not None
                    else math.nan for i, s in enumerate(run)])
    trans = np.array([translation_error_m(s.T_cam_world, T_true[i])
                      if s.T_cam_world is not None else math.nan for i, s in enumerate(run)])
    raw_rot = np.array([rotation_error_deg(s.raw_T_cam_world, T_true[i]) for i, s in
                        enumerate(run) if s.status == "tracked"])
    tracked = np.array([s == "tracked" for s in status])
    msg = (f"filtered vs truth: rotation median {np.nanmedian(rot[tracked]):.3f} max "
           f"{np.nanmax(rot):.3f} deg, translation median {np.nanmedian(trans[tracked]) * 1e3:.2f}"
           f" max {np.nanmax(trans) * 1e3:.2f} mm; raw rotation median {np.median(raw_rot):.3f};"
           f" {tracked.sum()} of {len(run)} tracked, others "
           f"{[(i, st) for i, st in enumerate(status) if st != 'tracked']}")
    assert tracked.mean() >= 0.95, msg
    assert np.median(rot[tracked]) <= 0.5 and np.median(trans[tracked]) <= 2e-3, msg
    a, b = truth["away_frames"]
    for i in range(a, b + 1):
        s = run[i]
        assert s.status in ("held", "lost") or rot[i] <= 2.0, f"frame {i}: {rot[i]:.2f} deg; {msg}"
    assert np.nanmax(rot) <= 3.0, msg
    for s in run:
        if s.status == "tracked":
            assert s.raw_T_cam_world.shape == (4, 4) and s.n_points >= 4
            assert s.reprojection_rms_px <= MAX_RMS_PX
        assert s.detect_ms > 0 and s.pose_ms >= 0


def test_unfiltered_tracker_returns_raw_poses(recording, frames, calib):
    tracker = Tracker(recording.board, calib, filter=False)
    for img, fr in zip(frames[:5], recording.ar_frames[:5], strict=True):
        s = tracker.update(img, fr.timestamp_s)
        assert s.status == "tracked"
        np.testing.assert_array_equal(s.T_cam_world, s.raw_T_cam_world)


def test_hold_then_lose_then_reacquire(recording, frames, calib):
    """Board seen for 10 frames, then 12 blank frames, then seen again, at 30 fps.

    hold_s = 0.25 s: blank frames up to 0.25 s after the last sighting (7 of them: 7/30 s =
    0.233 s, the 8th is 0.267 s) repeat the last pose; later ones are lost with no pose. On
    re-acquisition the filter restarts, so the first pose is the raw one unchanged.
    """
    tracker = Tracker(recording.board, calib, hold_s=0.25)
    blank = np.full_like(frames[0], 128)
    states = []
    for k in range(32):
        img = frames[k] if (k < 10 or k >= 22) else blank
        states.append(tracker.update(img, k / 30))
    assert [s.status for s in states] == (["tracked"] * 10 + ["held"] * 7 + ["lost"] * 5
                                          + ["tracked"] * 10)
    last = states[9].T_cam_world
    for s in states[10:17]:
        np.testing.assert_array_equal(s.T_cam_world, last)
        assert s.raw_T_cam_world is None and s.n_points == 0
        assert math.isnan(s.reprojection_rms_px)
    for s in states[17:22]:
        assert s.T_cam_world is None and s.raw_T_cam_world is None
    np.testing.assert_array_equal(states[22].T_cam_world, states[22].raw_T_cam_world)
    assert not np.array_equal(states[23].T_cam_world, states[23].raw_T_cam_world)


def test_zero_hold_loses_at_once(recording, frames, calib):
    tracker = Tracker(recording.board, calib, hold_s=0)
    assert tracker.update(frames[0], 0.0).status == "tracked"
    s = tracker.update(np.zeros_like(frames[0]), 1 / 30)
    assert s.status == "lost" and s.T_cam_world is None


def test_bad_pose_is_treated_as_no_detection(recording, frames, calib):
    """Pose-jump guard: corrupted correspondences (every third corner 20 px off, as from
    mislabelled corners) fit no pose well; the tracker holds the last good pose instead of
    jumping to the bad one."""
    tracker = Tracker(recording.board, calib)
    good = tracker.update(frames[0], 0.0)
    real_detect = tracker.detector.detect

    def scrambled(image):
        d = real_detect(image)
        d.image_points[::3] += 20.0
        return d

    tracker.detector.detect = scrambled
    s = tracker.update(frames[1], 1 / 30)
    assert s.status == "held" and s.raw_T_cam_world is None
    assert s.reprojection_rms_px > MAX_RMS_PX  # reported, though rejected
    np.testing.assert_array_equal(s.T_cam_world, good.T_cam_world)


@pytest.mark.parametrize("hold", [-0.1, math.nan, math.inf, "0.25", True, None])
def test_hold_s_is_checked(recording, calib, hold):
    with pytest.raises(InputError, match=r"hold_s: .*got " + repr(hold).replace(".", r"\.")):
        Tracker(recording.board, calib, hold_s=hold)


def test_timestamps_must_increase(recording, frames, calib):
    tracker = Tracker(recording.board, calib)
    tracker.update(frames[0], 0.5)
    with pytest.raises(InputError, match=r"0\.5 is not after the previous frame's 0\.5"):
        tracker.update(frames[1], 0.5)
    blank = np.zeros_like(frames[0])
    tracker.update(blank, 0.6)  # also checked while nothing is detected
    with pytest.raises(InputError, match=r"0\.55 is not after"):
        tracker.update(blank, 0.55)


def test_region_detection_gives_the_whole_frames_states(recording, frames, calib, run):
    """Looking for the board where the last pose puts it changes no state, pose or point
    count on the recording (whose board fills most of the view, so the frame is searched
    nearly always: the rule that a region over REGION_MAX_SHARE is not cropped)."""
    whole = Tracker(recording.board, calib, region=False)
    for st, img, fr in zip(run, frames, recording.ar_frames, strict=True):
        ref = whole.update(img, fr.timestamp_s)
        assert (st.status, st.n_points) == (ref.status, ref.n_points), fr.index
        if ref.raw_T_cam_world is not None:
            np.testing.assert_array_equal(st.raw_T_cam_world, ref.raw_T_cam_world)
    assert whole.region_frames == 0


def test_region_detection_follows_a_small_board_and_falls_back_on_loss():
    """A ChArUco board far away (a sixth of the frame) moving across it: after the first
    frame every detection is on the predicted region, with the whole frame's points and
    pose; once the board leaves the region (a jump of half the frame) the frame is searched
    again and the board found there."""
    from test_tracking_pose import SYNTH, facing_pose, render

    from ar_relight.core.board import BoardSpec

    board = BoardSpec("charuco", "DICT_4X4_50", 5, 4, 0.03, 0.022)
    rng = np.random.default_rng(11)
    a, b = Tracker(board, SYNTH, filter=False), Tracker(board, SYNTH, filter=False,
                                                       region=False)
    centres = [(0.075 - 0.004 * k, -0.06, 0.0) for k in range(8)] + [(0.30, -0.06, 0.0)]
    for k, c in enumerate(centres):
        img = render(board, facing_pose(20.0, 30.0, 0.9, c), rng)
        x, y = a.update(img, k / 30), b.update(img, k / 30)
        assert x.status == y.status == "tracked" and x.n_points == y.n_points, k
        np.testing.assert_allclose(x.raw_T_cam_world, y.raw_T_cam_world, atol=1e-9)
    assert a.region_frames == 7 and a.full_frames == 2
