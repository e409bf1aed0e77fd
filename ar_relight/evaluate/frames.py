"""What an evaluation reads: a recording's truth (``truth/``), its truth frames checked against
the recording, the AR camera's true response, and the recorded frames they are compared with.

The truth frames' file format is ``core.truth``: the stand-in world writes it (``world.truth``)
and ``world`` may import only ``core``, ``objects`` and ``tracking``, so the format lives in
``core`` and this module reads it.
"""

import json
from dataclasses import dataclass

import numpy as np

from ar_relight.core.errors import InputError
from ar_relight.core.imageio import read_exr, read_image8
from ar_relight.core.truth import TRUTH_FILES

RADIANCE_KEYS = tuple(TRUTH_FILES)


def read_truth(recording):
    """truth.json of a recording, or None when it has none."""
    if recording.truth is None or not (recording.truth / "truth.json").is_file():
        return None
    path = recording.truth / "truth.json"
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise InputError(path, f"not valid JSON: {e}") from None


def truth_frames(recording):
    """Frame indices with a truth composite (to keep during a replay)."""
    truth = read_truth(recording)
    return tuple(c["frame"] for c in truth.get("composites", [])) if truth else ()


@dataclass
class TruthFrame:
    """One truth frame, cropped to ``crop`` (x, y, w, h) of the AR frame.

    cover : (h, w) float32 in [0, 1], the object's pixel coverage.
    composite : (bh, bw, 3) uint8, what the camera would have delivered (sensor noise
        included) over ``box`` (x, y, w, h), the object's box within the crop.
    radiance : {key of RADIANCE_KEYS: (h, w, 3) float32}, radiance before the sensor (on the
        object's pixels) and shadow ratios (off them); keys the recording lacks are absent (an
        older truth has none).
    """

    frame: int
    crop: tuple
    cover: np.ndarray
    composite: np.ndarray
    radiance: dict
    noise: dict
    state: int | None
    box: tuple = None
    # (3,) the AR camera's linear signal per unit of true radiance on this frame (its actual
    # exposure times its gain and white balance), None: an older truth (the manifest's
    # exposure, gain 1)
    signal_per_radiance: tuple | None = None

    def meter(self, exposure_s):
        """(3,) float32: what turns the true response's linear signal into true radiance
        (divide by it): :attr:`signal_per_radiance`, else ``exposure_s`` per channel."""
        v = self.signal_per_radiance
        return np.asarray(v if v is not None else (exposure_s,) * 3, np.float32)

    def ratio(self, direct=False):
        """(h, w, 3) float32 per-channel truth shadow ratio, or None without it (the truth
        keeps no direct-light ratio: a direct-light comparison has no shadow)."""
        return None if direct else self.radiance.get("ratio")


def _image(path, shape, dtype_name):
    if not path.is_file():
        raise InputError(path, "missing: the truth folder does not hold what truth.json lists")
    img = read_image8(path) if dtype_name == "png" else read_exr(path)
    if img.shape[:2] != shape:
        raise InputError(path, f"is {img.shape[1]}x{img.shape[0]}, not the {shape[1]}x"
                               f"{shape[0]} its crop says")
    return img


def load_truth_frames(recording, truth=None, size=None):
    """Every truth frame of a recording, read and checked against it.

    ``size`` (w, h): the AR video's frame size, which every crop must lie in.

    Raises
    ------
    InputError
        Naming truth.json or the file: a frame number the recording does not have, a crop
        outside the frame, a render whose size is not its crop's, a missing file.
    """
    truth = read_truth(recording) if truth is None else truth
    if truth is None:
        return []
    meta = recording.truth / "truth.json"
    n = len(recording.ar_frames)
    out = []
    for c in truth.get("composites", []):
        i = c.get("frame")
        if not isinstance(i, int) or not 0 <= i < n:
            raise InputError(meta, f"composite frame {i!r}: the recording has frames 0..{n - 1}")
        x, y, w, h = (int(v) for v in c["crop_xywh"])
        if size is not None and (x < 0 or y < 0 or w < 1 or h < 1 or x + w > size[0]
                                 or y + h > size[1]):
            raise InputError(meta, f"frame {i}: crop {[x, y, w, h]} lies outside the "
                                   f"{size[0]}x{size[1]} frames")
        cover = read_image8(recording.truth / c["object_coverage"])
        cover = cover[..., 0] if cover.ndim == 3 else cover
        if size is not None and cover.shape != (size[1], size[0]):
            raise InputError(recording.truth / c["object_coverage"],
                             f"is {cover.shape[1]}x{cover.shape[0]}, not the video's "
                             f"{size[0]}x{size[1]}")
        cover = cover[y:y + h, x:x + w].astype(np.float32) / 255.0
        bx, by, bw, bh = (int(v) for v in c.get("object_box_xywh", (0, 0, w, h)))
        if bx < 0 or by < 0 or bw < 1 or bh < 1 or bx + bw > w or by + bh > h:
            raise InputError(meta, f"frame {i}: object box {[bx, by, bw, bh]} lies outside "
                                   f"its {w}x{h} crop")
        comp = _image(recording.truth / c["file"], (bh, bw), "png")
        radiance = {k: _image(recording.truth / c[k], (h, w), "exr")
                    for k in RADIANCE_KEYS if k in c}
        out.append(TruthFrame(i, (x, y, w, h), cover, comp, radiance, c.get("noise", {}),
                              c.get("state"), (bx, by, bw, bh), _meter(meta, i, c)))
    return out


def _meter(meta, i, c):
    v = c.get("signal_per_radiance")
    if v is None:
        return None
    v = np.asarray(v, np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
        raise InputError(meta, f"frame {i}: signal_per_radiance must be 3 positive numbers, "
                               f"got {c['signal_per_radiance']!r}")
    return tuple(v.tolist())


def probe_view_truth(recording, truth, state):
    """(H, 2H, 3) float32: what the probe saw in lighting state ``state`` (its index), in the
    probe's own radiance units (the truth's true radiance times the probe camera's gain and
    white balance: what a perfect capture gives), or None where the truth has no probe view
    (an older truth, or a probe standing on the table). Read from the file; runs clockwise
    like every map file."""
    from ar_relight.envmap import read_envmap

    entry = truth["lighting_states"][state]
    if "probe_view_env" not in entry:
        return None
    sensor = truth["probe_camera"]["sensor"]
    units = float(sensor.get("gain", 1.0)) * np.asarray(sensor.get("white_balance",
                                                                    (1.0, 1.0, 1.0)), float)
    return (read_envmap(recording.truth / entry["probe_view_env"]) * units).astype(np.float32)


def capture_truth(recording, truth, state_name):
    """What a capture of the probe's sequence of lighting state ``state_name`` is measured
    against: :func:`probe_view_truth` where the truth has it, else the state's map (an older
    truth, whose probe stood where the map is seen from, with the probe's gain 1)."""
    from ar_relight.envmap import read_envmap

    names = [s["name"] for s in truth["lighting_states"]]
    view = probe_view_truth(recording, truth, names.index(state_name))
    if view is not None:
        return view
    return read_envmap(recording.truth / truth["lighting_states"][names.index(state_name)]["env"])


def true_response_table(recording):
    """(256, 3) float32 inverse response of the AR camera from the truth, or None."""
    path = recording.truth / "response_ar.csv" if recording.truth is not None else None
    if path is None or not path.is_file():
        return None
    table = np.loadtxt(path, delimiter=",", skiprows=1, dtype=np.float64)
    if table.shape != (256, 4):
        raise InputError(path, f"expected 256 rows of z,r,g,b, got shape {table.shape}")
    return table[:, 1:].astype(np.float32)


def decode_frames(video, wanted):
    """{frame index: (H, W, 3) uint8 RGB} of the recorded frames ``wanted`` (a set of indices)
    of the AR video, decoded in order from the start."""
    import cv2

    frames = {}
    if not wanted:
        return frames
    cap = cv2.VideoCapture(str(video))
    try:
        for i in range(max(wanted) + 1):
            ok, bgr = cap.read()
            if not ok:
                break
            if i in wanted:
                frames[i] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    finally:
        cap.release()
    return frames


def crop(img, c):
    """``img`` (H, W, ...) cut to ``c`` (x, y, w, h) pixels, contiguous."""
    x, y, w, h = c
    return np.ascontiguousarray(img[y:y + h, x:x + w])
