"""Capture stage: bracketed probe frames (a recording, photos or a camera) → camera response,
HDR merge, environment map through the probe's geometry.

Where things live: ``bracket`` (a bracket's frames and times), ``response`` (the camera's
inverse response), ``clipping`` (the "proved clipped" rule the merge and the response share),
``merge`` (the HDR merge of 8-bit frames), ``panorama`` and ``probe`` (the scanning rig's
views → map), ``photos`` (offline photos: exposures, alignment, ghosts, merge),
``rig_photos`` (loose photos of the rig), ``device`` (a live UVC probe camera) and
``geometry`` (the probe geometries, one module each, and their registry ``GEOMETRIES``).
"""

from ar_relight.capture.bracket import Bracket, load_sequence, load_view, make_bracket
from ar_relight.capture.geometry import (
    GEOMETRIES,
    Geometry,
    GeometryResult,
    fill_from_neighbours,
    find_circle,
)
from ar_relight.capture.merge import MergeResult, consistent_frames, merge_bracket
from ar_relight.capture.panorama import (
    MAX_HOLE_FRACTION,
    PanoramaOperator,
    assemble,
    build_operator,
)
from ar_relight.capture.probe import MAP_HEIGHT, CaptureResult, ProbeCapture
from ar_relight.capture.response import (
    RESPONSE_METHODS,
    WELL_EXPOSED,
    InverseResponse,
    calibrated_response,
    read_response,
    recover_response,
    response_path,
    srgb_response,
    write_response,
)

__all__ = [
    "GEOMETRIES",
    "MAP_HEIGHT",
    "MAX_HOLE_FRACTION",
    "RESPONSE_METHODS",
    "WELL_EXPOSED",
    "Bracket",
    "CaptureResult",
    "Geometry",
    "GeometryResult",
    "InverseResponse",
    "MergeResult",
    "PanoramaOperator",
    "ProbeCapture",
    "assemble",
    "build_operator",
    "calibrated_response",
    "consistent_frames",
    "fill_from_neighbours",
    "find_circle",
    "load_sequence",
    "load_view",
    "make_bracket",
    "merge_bracket",
    "read_response",
    "recover_response",
    "response_path",
    "srgb_response",
    "write_response",
]
