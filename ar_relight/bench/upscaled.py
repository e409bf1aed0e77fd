"""A recording's AR camera made larger: its frames upscaled, its intrinsics scaled with them.

For benchmarks at a webcam's 1280×720 from a recording made at 640×480. Each AR frame is
resized (bilinear) to the new size and written again as Motion-JPEG; the calibration becomes
that of the larger image, pixel centres kept (``u' = s_x (u + ½) − ½``, likewise v; the
distortion coefficients act on normalised coordinates and stay). A change of aspect (4:3 to
16:9) scales x and y apart: a camera with fx ≠ fy, which OpenCV's model and this pipeline
take as they are. The probe, its sequences and the AR camera's response (copied beside the
new calibration) are the recording's; the truth is left out (its frames are of the old size).
"""

import shutil
from pathlib import Path

import cv2
import numpy as np

from ar_relight.capture.response import response_path
from ar_relight.core.calibration import CameraCalibration, read_calibration, write_calibration
from ar_relight.core.camera import resampled_intrinsics
from ar_relight.core.errors import InputError
from ar_relight.core.recording import load_recording, write_manifest

MJPEG_QUALITY = 95  # as near the source frames as the codec keeps them


def scaled_calibration(calibration, width, height):
    """``calibration`` (a CameraCalibration with its size) for the image resized to
    ``width`` × ``height`` pixels."""
    if calibration.width is None or calibration.height is None:
        raise InputError(calibration.source or "calibration",
                         "image_width/image_height unknown: cannot scale it")
    K = resampled_intrinsics(calibration.camera_matrix, width / calibration.width,
                             height / calibration.height)
    extra = {k: v for k, v in calibration.extra.items() if k != "rms_reprojection_error_px"}
    return CameraCalibration(K, np.asarray(calibration.dist_coeffs, np.float64), int(width),
                             int(height), extra)


def upscaled_recording(recording, width, height, folder):
    """Write ``recording`` (a folder or a loaded Recording) with its AR frames at
    ``width`` × ``height`` into ``folder`` (made; must not hold a recording); returns the
    folder's Path."""
    rec = recording if hasattr(recording, "ar_frames") else load_recording(recording)
    folder = Path(folder)
    (folder / "ar").mkdir(parents=True, exist_ok=True)
    calib = scaled_calibration(read_calibration(rec.ar_calibration), width, height)
    cal_path = folder / "ar_camera.yml"
    write_calibration(cal_path, calib)
    src_response = response_path(rec.ar_calibration)
    if src_response.is_file():
        shutil.copyfile(src_response, response_path(cal_path))
    video = folder / "ar" / "frames.avi"
    cap = cv2.VideoCapture(str(rec.ar_video))
    out = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (width, height))
    out.set(cv2.VIDEOWRITER_PROP_QUALITY, MJPEG_QUALITY)
    try:
        for fr in rec.ar_frames:
            ok, bgr = cap.read()
            if not ok:
                raise InputError(rec.ar_video, f"frame {fr.index} could not be decoded")
            out.write(cv2.resize(bgr, (width, height), interpolation=cv2.INTER_LINEAR))
    finally:
        cap.release()
        out.release()
    write_manifest(folder, name=f"{rec.name}_{width}x{height}", board=rec.board,
                   ar_calibration=cal_path, ar_video=video, ar_frames=rec.ar_frames,
                   probe_calibration=Path(rec.probe_calibration).resolve(),
                   probe_sequences=rec.probe_sequences,
                   calibration_sequences=(),
                   response_sequences=rec.response_sequences or None,
                   created_by=f"ar-relight bench: {rec.name} upscaled to {width}x{height}",
                   probe_position_m=rec.probe_position_m)
    return folder
