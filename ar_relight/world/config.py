"""Every knob of the stand-in world. The dataclass's defaults are what a world file's missing
key means; the bundled worlds are files (``world/worlds/*.toml``, read and named by
:mod:`ar_relight.world.config_file`); :meth:`WorldConfig.small` is a few frames for tests of
the generator itself."""

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ar_relight.core.board import BoardSpec
from ar_relight.core.calibration import CameraCalibration
from ar_relight.core.camera import resampled_intrinsics
from ar_relight.core.errors import ParameterError
from ar_relight.core.mesh_frame import MeshImport, format_of
from ar_relight.world.room import check_eye, check_lamp, default_states
from ar_relight.world.sensor import ResponseCurve, Sensor
from ar_relight.world.trajectory import path_settings


def _intrinsics(fx, fy, cx, cy):
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


# The second probe sequence starts this long after the change of light.
PROBE_AFTER_CHANGE_S = 0.1
# Truth frames of a new light start this long after its probe sequence is complete: the
# pipeline's capture and relighting (about 1 s on 2 cores) before it can show that light.
TRUTH_SETTLE_S = 1.0


@dataclass(frozen=True)
class CameraSpec:
    """A simulated camera: true intrinsics (OpenCV model), distortion, sensor, image size."""

    name: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple
    sensor: Sensor

    @property
    def K(self):
        return _intrinsics(self.fx, self.fy, self.cx, self.cy)

    def scaled(self, s):
        """The same lens on a sensor with ``s`` times the pixels per side."""
        K = resampled_intrinsics(self.K, s)
        return replace(self, width=round(self.width * s), height=round(self.height * s),
                       fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]),
                       cy=float(K[1, 2]))

    def calibration(self):
        """The camera's true intrinsics as a :class:`~ar_relight.core.calibration.
        CameraCalibration` (what a perfect calibration would find)."""
        return CameraCalibration(self.K, np.asarray(self.dist, np.float64), self.width,
                                 self.height)

    def to_dict(self):
        return {"width": self.width, "height": self.height, "camera_matrix": self.K.tolist(),
                "distortion_coefficients": list(self.dist), "sensor": self.sensor.to_dict()}


AR_CAMERA = CameraSpec(
    "ar", 640, 480, 604.2, 602.8, 322.6, 236.9, (-0.214, 0.082, 0.0007, -0.0005, 0.0),
    Sensor(ResponseCurve((2.1, 2.2, 2.15), (0.42, 0.40, 0.45)), 9000.0, 3.0))

PROBE_CAMERA = CameraSpec(
    "probe", 640, 480, 228.4, 228.1, 319.3, 241.2, (-0.061, 0.0042, 0.0, 0.0, 0.0),
    Sensor(ResponseCurve((1.9, 1.8, 1.85), (0.55, 0.60, 0.65)), 12000.0, 2.5))

AR_BOARD = BoardSpec("charuco", "DICT_5X5_100", 7, 5, 0.04, 0.03)
CALIBRATION_BOARD = BoardSpec("charuco", "DICT_4X4_100", 9, 6, 0.03, 0.022)


@dataclass(frozen=True)
class WorldConfig:
    """Parameters of one generated recording.

    Sizes in pixels, times in seconds, lengths in metres. ``render_scale`` renders each frame
    at that many times the output resolution before distortion and area downsampling.
    ``sampler`` is Mitsuba's: its low-discrepancy sampler needs ``spp`` a power of 4, and at
    16 spp it leaves about a third of the per-pixel noise the independent sampler leaves.
    """

    name: str = "tabletop_default"
    seed: int = 7
    env_height: int = 256
    env_supersample: int = 4
    ar_camera: CameraSpec = AR_CAMERA
    probe_camera: CameraSpec = PROBE_CAMERA
    board: BoardSpec = AR_BOARD
    calibration_board: BoardSpec = CALIBRATION_BOARD
    n_frames: int = 240  # the second light scored from frame 183 (check_scored)
    fps: float = 30.0
    change_frame: int = 90
    n_composites: int = 8
    probe_yaw_steps: int = 4
    probe_pitch_deg: tuple = (-52.0, 0.0, 52.0)
    probe_exposures_s: tuple = (1 / 8000, 1 / 1000, 1 / 125, 1 / 15, 1 / 2)
    probe_frame_interval_s: float = 1 / 30
    probe_supersample: int = 2
    n_calibration_ar: int = 18
    n_calibration_probe: int = 14
    calibration_distance_ar_m: tuple = (0.3, 0.55)
    calibration_distance_probe_m: tuple = (0.18, 0.3)
    response_exposures_s: tuple = (1 / 2000, 1 / 500, 1 / 125, 1 / 30, 1 / 8, 0.25, 0.35, 0.5,
                                   0.71, 1.0, 1.41, 2.0)
    spp: int = 16
    sampler: str = "ldsampler"
    render_scale: int = 1
    max_depth: int = 3
    # Truth frames (world.truth): the object's pixels from truth_renders independent renders
    # of truth_spp samples, averaged (1024 spp: ~0.9 % per-pixel noise on the knot); the
    # shadow from truth_shadow_renders pairs (with and without the object) of
    # truth_shadow_spp (~1.3 % in the ratio); all bounces that matter (max_depth 8: depth 3
    # misses ~3 % of the knot's light); the budget's renders (direct light only, no table) at
    # budget_spp. Their noise is measured from the independent renders and stored.
    truth_spp: int = 256
    truth_renders: int = 4
    truth_shadow_spp: int = 64
    truth_shadow_renders: int = 2
    truth_max_depth: int = 8
    budget_spp: int = 64
    board_px_per_m: float = 8000.0
    table_albedo: tuple = (0.5, 0.5, 0.5)
    ar_target_exposure: float = 0.12
    board_white: float = 0.85
    board_black: float = 0.04
    object_name: str = "torus_knot"
    occluder_frames: tuple = (40, 66)
    away_frames: tuple = (122, 146)
    video_quality: int = 90
    extra: dict = field(default_factory=dict)
    # The room's lighting states (room.LightingState), the first until change_frame.
    lights: tuple = field(default_factory=default_states)
    # The AR camera's exposure: None, metered per lighting state (ar_target_exposure, with
    # the camera's gain) and announced in the manifest; or fixed seconds. Steps: (frame,
    # factor, announced) from that frame on the exposure is factor times what it was; an
    # unannounced one is not in the manifest (a webcam that will not lock its exposure).
    ar_exposure_s: float | None = None
    ar_exposure_steps: tuple = ()
    # A mesh file instead of the demo object, read as the pipeline reads it by default
    # (``core.mesh_frame``: its format's up axis, resting on the table, its footprint centred
    # at ``placement``), with the import settings below; and the object's diffuse albedo
    # (linear RGB; None: the demo's own, 0.7 for a file).
    object_mesh: str | None = None
    object_up: str | None = None
    object_units: str | None = None
    object_scale: float | None = None
    object_fit_m: float | None = None
    object_keep_origin: bool = False
    object_albedo: tuple | None = None
    object_at: tuple | None = None
    probe_at: tuple | None = None
    # Whether the manifest says where the probe stood (False: the pipeline has to find it).
    probe_in_manifest: bool = True
    truth_eye: tuple | None = None
    trajectory: dict = field(default_factory=dict)

    def __post_init__(self):
        if len(self.lights) < 2:
            raise ParameterError("lights", f"a session needs 2 lighting states (before and "
                                           f"after the change), got {len(self.lights)}")
        for k, state in enumerate(self.lights):
            for j, lamp in enumerate(state.lamps):
                check_lamp(lamp, f"lights[{k}].lamps[{j}]")
        v = self.object_at
        if v is not None and (len(v) != 2 or not np.all(np.isfinite(np.asarray(v, float)))):
            raise ParameterError("object_at", f"must be 2 finite numbers (metres) or None, "
                                              f"got {v!r}")
        for state in self.lights:  # both points must lie in the room, off the lamps
            check_eye(self.probe_at, state, "probe_at")
            check_eye(self.truth_eye, state, "truth_eye")
        if not 0 < self.change_frame < self.n_frames:
            raise ParameterError("change_frame", f"must lie inside the session's "
                                                 f"{self.n_frames} frames, got "
                                                 f"{self.change_frame}")
        t = self.ar_exposure_s
        if t is not None and not (np.isfinite(t) and t > 0):
            raise ParameterError("ar_exposure_s", f"must be positive seconds or None, got {t!r}")
        for k, step in enumerate(self.ar_exposure_steps):
            frame, factor, _ = step
            if not (0 < frame < self.n_frames and np.isfinite(factor) and factor > 0):
                raise ParameterError(f"ar_exposure_steps[{k}]", f"needs a frame inside the "
                                     f"session and a positive factor, got {tuple(step)}")
        if self.object_mesh is not None and not Path(self.object_mesh).is_file():
            raise ParameterError("object_mesh", f"no such file: {self.object_mesh}")
        _ = self.mesh_import  # the import settings checked now
        path_settings(self.trajectory)

    def check_scored(self):
        """Refuse a session that ends before a truth frame of its second light can be scored
        (``settle_frame``): its truth would show the old light, or none. World files are
        checked so (``config_file``); a world made in code for the generator's own tests
        (:meth:`small`) is not."""
        settle = self.settle_frame()
        starts, length = self.probe_starts()
        if self.n_composites > 1 and settle >= self.n_frames:
            raise ParameterError("n_frames", f"the session ends before the second light can "
                                             f"be scored: its probe sequence is complete at "
                                             f"{starts[1] + length:.2f} s, and truth frames "
                                             f"start {TRUTH_SETTLE_S:g} s later, at frame "
                                             f"{settle}; needs more than {settle} frames, "
                                             f"got {self.n_frames}")

    def probe_starts(self):
        """Start times (s) of the two probe sequences: the first complete just before the
        first AR frame, the second ``PROBE_AFTER_CHANGE_S`` after the change; and the
        sequence's duration (s)."""
        from ar_relight.world.probe import rig_angles

        n = len(rig_angles(self.probe_yaw_steps, self.probe_pitch_deg)) * len(
            self.probe_exposures_s)
        dt = self.probe_frame_interval_s
        return [-(n + 6) * dt, self.change_frame / self.fps + PROBE_AFTER_CHANGE_S], n * dt

    def settle_frame(self):
        """The first frame a truth frame of the second light may be: ``TRUTH_SETTLE_S`` after
        its probe sequence is complete."""
        starts, length = self.probe_starts()
        return int(np.ceil((starts[1] + length + TRUTH_SETTLE_S) * self.fps))

    def ar_exposures(self, base):
        """(actual, reported) exposure times (n_frames,) float64 of the AR camera: ``base``
        (one per lighting state, seconds) times the steps so far, announced ones only in
        the reported."""
        state = np.arange(self.n_frames) >= self.change_frame
        actual = np.asarray(base, float)[state.astype(int)]
        reported = actual.copy()
        for frame, factor, announced in self.ar_exposure_steps:
            actual[frame:] *= factor
            if announced:
                reported[frame:] *= factor
        return actual, reported

    @property
    def mesh_import(self):
        """How ``object_mesh`` is read (:class:`~ar_relight.core.mesh_frame.MeshImport`);
        a bad setting is refused naming its field (``object_fit_m``)."""
        try:
            importing = MeshImport(self.object_up, self.object_units, self.object_scale,
                                   self.object_fit_m, self.object_keep_origin)
            if self.object_mesh is not None:
                importing.check_format(format_of(self.object_mesh), self.object_mesh)
            return importing
        except ParameterError as e:
            raise ParameterError(f"object_{e.what}", e.problem) from None

    @property
    def placement(self):
        """(x, y, 0) float64 metres, world frame: where the object's origin stands."""
        bw, bh = self.board.size_m
        xy = (bw / 2, -bh / 2) if self.object_at is None else self.object_at
        return np.array([xy[0], xy[1], 0.0])

    @classmethod
    def small(cls, seed=7):
        """A few frames at low resolution: for tests of the generator itself (seconds)."""
        ar = AR_CAMERA.scaled(0.5)
        probe = PROBE_CAMERA  # wide lens: fewer pixels would not show enough board corners
        return cls(name="tabletop_small", seed=seed, env_height=64, env_supersample=2,
                   ar_camera=ar, probe_camera=probe, n_frames=12, change_frame=6,
                   n_composites=2, n_calibration_ar=8, n_calibration_probe=8,
                   response_exposures_s=(1 / 60, 1 / 8, 1.0, 2.0), spp=4, render_scale=1,
                   calibration_distance_ar_m=(0.2, 0.28),
                   max_depth=2, board_px_per_m=3000.0, occluder_frames=(2, 4),
                   truth_spp=16, truth_renders=2, truth_shadow_spp=4, truth_shadow_renders=2,
                   truth_max_depth=3, budget_spp=4,
                   away_frames=(8, 9), probe_supersample=1, probe_at=(0.42, 0.06, 0.10),
                   ar_exposure_steps=((3, 2.0, False),))
