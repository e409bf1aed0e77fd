"""Every knob of the stand-in world, with the default recording's values and a small preset."""

from dataclasses import dataclass, field, replace

import numpy as np

from ar_relight.core.board import BoardSpec
from ar_relight.world.sensor import ResponseCurve, Sensor


def _intrinsics(fx, fy, cx, cy):
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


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
        return replace(self, width=round(self.width * s), height=round(self.height * s),
                       fx=self.fx * s, fy=self.fy * s, cx=(self.cx + 0.5) * s - 0.5,
                       cy=(self.cy + 0.5) * s - 0.5)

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
    n_frames: int = 180
    fps: float = 30.0
    change_frame: int = 90
    n_composites: int = 20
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

    @classmethod
    def small(cls, seed=7):
        """A few frames at low resolution: for tests of the generator itself (seconds)."""
        ar = AR_CAMERA.scaled(0.5)
        probe = PROBE_CAMERA  # wide lens: fewer pixels would not show enough board corners
        return cls(name="tabletop_small", seed=seed, env_height=64, env_supersample=2,
                   ar_camera=ar, probe_camera=probe, n_frames=12, change_frame=6,
                   n_composites=2, n_calibration_ar=8, n_calibration_probe=8,
                   response_exposures_s=(1 / 1000, 1 / 250, 1 / 60), spp=4, render_scale=1,
                   calibration_distance_ar_m=(0.2, 0.28),
                   max_depth=2, board_px_per_m=3000.0, occluder_frames=(2, 4),
                   away_frames=(8, 9), probe_supersample=1)
