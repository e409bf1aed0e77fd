"""Offline bracketed photos → one HDR radiance image: exposures, alignment, ghosts, merge.

Convention
----------
Photos are files of one camera at several exposures: 8-bit JPEG/PNG (a camera's non-linear
output; its response is recovered from the bracket with ``capture.response``) or 16-bit
PNG/TIFF (a raw developer's *linear* output: level / 65535 is the exposure, full scale the
clip point). In memory they are RGB, row 0 on top, sorted by exposure (shortest first).

Modules: ``exposures`` (EXIF, list files, one scale), ``load`` (decoding, alignment),
``merge`` (exposure times checked against the photos at both bit depths, ghosts, the
merge); the "proved clipped" rule they share with the response
recovery is ``capture.clipping``.
"""

from ar_relight.capture.photos.exposures import (
    LIST_TIMES,
    Exposures,
    PhotoExposure,
    exif_exposure,
    read_list,
    read_photo_exposures,
)
from ar_relight.capture.photos.load import PhotoBracket, load_photos, read_photo
from ar_relight.capture.photos.merge import PhotoMerge, check_times, merge_photos

__all__ = [
    "LIST_TIMES",
    "Exposures",
    "PhotoBracket",
    "PhotoExposure",
    "PhotoMerge",
    "check_times",
    "exif_exposure",
    "load_photos",
    "merge_photos",
    "read_list",
    "read_photo",
    "read_photo_exposures",
]
