"""Camera device indices: the one rule every path that opens a camera by number checks first.

OpenCV's ``cv2.VideoCapture(index)`` reads ``index // 100`` as a backend (200 is V4L2's
camera 0), takes -1 as "any camera" (seen to crash the process with a segmentation fault
when none answers) and raises its overload error for a number beyond a C ``int``. So an
index is an integer 0..99, checked before OpenCV sees it: on Linux camera N is
``/dev/videoN``.
"""

from ar_relight.core.errors import ParameterError
from ar_relight.core.params import Param

#: A camera's OpenCV index (``/dev/videoN`` on Linux).
DEVICE_INDEX = Param("camera", None, "OpenCV camera index (/dev/videoN on Linux)", lo=0, hi=99,
                     metavar="N")


def device_index(value, what="camera", shown=None):
    """``value`` (int or its decimal text, e.g. ``"3"``) as a camera index 0..99, or a
    :class:`~ar_relight.core.errors.ParameterError` naming ``what`` and the value as the user
    gave it (``shown``: ``"camera:-1"`` for ``--probe camera:-1``).

    >>> device_index("2")
    2
    """
    text = str(value).strip()
    try:
        index = int(text) if isinstance(value, str) else value
        if index is None:
            raise ValueError
        return DEVICE_INDEX.check(index, what)
    except (ValueError, ParameterError):
        raise ParameterError(what, f"a camera index is an integer in {DEVICE_INDEX.lo}.."
                                   f"{DEVICE_INDEX.hi} (OpenCV reads N // 100 as a backend), "
                                   f"got {shown or text!r}") from None
