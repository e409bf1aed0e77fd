"""Exposures of offline photos: from EXIF or a list file, put on one scale.

*Exposure*: from EXIF (ExposureTime, FNumber, ISO in the Exif IFD) or a list file. Photos
whose aperture or ISO differ are put on one scale, the first photo's::

    relative = t * (N_ref / N)^2 * (ISO / ISO_ref)        # seconds at the reference's N, ISO

so the merged radiance is ``level -> response -> / relative`` in the same relative units as
every other capture (``docs/ARCHITECTURE.md``: Radiance).

*List file* (OpenCV's ``list.txt`` form): ``NAME VALUE [YAW_DEG PITCH_DEG]`` per line, ``#``
comments, names relative to the list's folder, VALUE a number or a fraction (``1/1024``).
Whether VALUE is seconds or the inverse (OpenCV's own tutorial data writes 1/t: its
``memorial00.png 0.03125`` is the 32 s frame) cannot be told from the numbers (1/t of a set
of times is another plausible set of times), so it is said: by the caller (``times=``,
``--list-times``), or in the file by a comment ``# times: seconds`` / ``# times: inverse``, or
by a comment saying ``in seconds`` (Debevec's lists do). Otherwise the list is refused.
A name that matches no photo is matched by its stem (Debevec's Memorial list names ``.ppm``
files distributed as ``.png``), and that is noted.
"""

import re
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.image_header import pillow_open

EXIF_IFD = 0x8769
EXPOSURE_TIME = 0x829A
F_NUMBER = 0x829D
ISO_SPEED = 0x8827  # ISOSpeedRatings (EXIF 2.2) / PhotographicSensitivity (2.3)
LIST_TIMES = ("seconds", "inverse")


@dataclass(frozen=True)
class PhotoExposure:
    """One photo's exposure.

    Attributes
    ----------
    path : str; time_s : float seconds; f_number, iso : float or None (unknown).
    relative : float, seconds at the reference photo's aperture and ISO (see module doc).
    source : str, ``exif`` or the list file's path.
    yaw_deg, pitch_deg : float or None, a rig view's angles (list files with four columns).
    """

    path: str
    time_s: float
    f_number: float | None
    iso: float | None
    relative: float
    source: str
    yaw_deg: float | None = None
    pitch_deg: float | None = None


class Exposures(list):
    """A list of :class:`PhotoExposure` with ``notes`` (list of str): how they were found
    and normalised."""

    def __init__(self, items, notes):
        super().__init__(items)
        self.notes = list(notes)



def _number(value):
    """An EXIF value (IFDRational, tuple, int) → float or None."""
    if isinstance(value, tuple | list):
        value = value[0] if value else None
    try:
        v = float(value)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return v if np.isfinite(v) and v > 0 else None


def exif_exposure(path):
    """(time_s, f_number, iso) from a photo's EXIF, each None when absent; the header's size
    is checked first (:func:`ar_relight.core.image_header.pillow_open`)."""
    from PIL import UnidentifiedImageError

    try:
        with pillow_open(path) as img:  # a TIFF reads its Exif IFD from the open file
            exif = img.getexif()
            ifd = exif.get_ifd(EXIF_IFD)
    except (OSError, UnidentifiedImageError, ValueError) as e:
        raise InputError(path, f"cannot read the photo's metadata: {e}") from None

    def tag(t):
        v = _number(ifd.get(t))
        return v if v is not None else _number(exif.get(t))  # some writers put it in IFD0

    return tag(EXPOSURE_TIME), tag(F_NUMBER), tag(ISO_SPEED)


def _list_value(text, where):
    try:
        v = float(Fraction(text))
    except (ValueError, ZeroDivisionError):
        raise InputError(where, f"expected a number or fraction, got {text!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise InputError(where, f"exposure must be positive, got {text!r}")
    return v


def read_list(list_file, times=None):
    """A list file (see the module doc) → {name: (seconds, yaw_deg|None, pitch_deg|None)},
    the convention used, and a note on how it was decided."""
    list_file = Path(list_file)
    if not list_file.is_file():
        raise InputError(list_file, "list file not found")
    if times is not None and times not in LIST_TIMES:
        raise ParameterError("list_times", f"must be one of {', '.join(LIST_TIMES)}, got "
                                           f"{times!r}")
    lines = list_file.read_text(errors="replace").splitlines()
    said = None
    for line in lines:
        if line.lstrip().startswith("#"):
            m = re.search(r"times\s*:\s*(seconds|inverse)", line, re.I)
            if m:
                said = m.group(1).lower()
            elif re.search(r"in seconds", line, re.I) and said is None:
                said = "seconds"
    how = "given" if times is not None else "the file says so"
    times = times or said
    if times is None:
        raise InputError(list_file, "does not say whether its values are exposure times in "
                                    "seconds or their inverse (OpenCV's own lists give 1/t); "
                                    "pass --list-times seconds|inverse or add a line "
                                    "'# times: seconds'")
    entries = {}
    for n, line in enumerate(lines, 1):
        parts = line.split("#", 1)[0].split()
        if not parts:
            continue
        where = f"{list_file}: line {n}"
        if len(parts) == 1 and parts[0].isdigit() and not entries:
            continue  # a count line, as some lists start with
        if len(parts) not in (2, 4):
            raise InputError(where, f"expected 'NAME VALUE' or 'NAME VALUE YAW_DEG PITCH_DEG', "
                                    f"got {line.strip()!r}")
        v = _list_value(parts[1], where)
        angles = (None, None)
        if len(parts) == 4:
            try:
                angles = (float(parts[2]), float(parts[3]))
            except ValueError:
                raise InputError(where, f"yaw/pitch must be numbers, got {parts[2:]}") from None
        entries[parts[0]] = (v if times == "seconds" else 1.0 / v, *angles)
    if not entries:
        raise InputError(list_file, "no 'NAME VALUE' lines")
    return entries, times, f"list values are {times} ({how})"


def read_photo_exposures(paths, list_file=None, times=None):
    """Each photo's exposure, normalised to the first photo's aperture and ISO.

    Parameters
    ----------
    paths : sequence of str/Path, the photos.
    list_file : optional list file (then EXIF is not read); ``times`` its convention
        (``seconds`` or ``inverse``; None: the file must say, see the module doc).

    Returns
    -------
    Exposures : list of PhotoExposure in the order of ``paths``, with ``.notes``.

    Raises
    ------
    InputError
        Naming the first photo without an exposure time (no EXIF ExposureTime and no list),
        a photo the list does not name, or one whose aperture or ISO is unknown while the
        others' differ.
    """
    paths = [Path(p) for p in paths]
    for p in paths:
        if not p.is_file():
            raise InputError(p, "photo not found")
    notes = []
    if list_file is not None:
        entries, _, how = read_list(list_file, times)
        notes.append(f"exposures from {list_file}: {how}")
        by_stem = {}
        for name in entries:
            by_stem.setdefault(Path(name).stem, []).append(name)
        stem_matched = []
        out = []
        for p in paths:
            name = next((k for k in entries if Path(k).name == p.name), None)
            if name is None and len(by_stem.get(p.stem, ())) == 1:
                name = by_stem[p.stem][0]
                stem_matched.append(f"{name} -> {p.name}")
            if name is None:
                raise InputError(p, f"not named in the list {list_file}")
            t, yaw, pitch = entries[name]
            out.append(PhotoExposure(str(p), t, None, None, t, str(list_file), yaw, pitch))
        if stem_matched:
            notes.append(f"{len(stem_matched)} list names matched by stem (e.g. "
                         f"{stem_matched[0]})")
        return Exposures(out, notes)
    found = [exif_exposure(p) for p in paths]
    for p, (t, _, _) in zip(paths, found, strict=True):
        if t is None:
            raise InputError(p, "no exposure time: the photo has no EXIF ExposureTime; give "
                                "a list file (--list, 'NAME SECONDS' per line)")
    ref = found[0]
    factors = []
    for k, label in ((1, "aperture (FNumber)"), (2, "ISO")):
        vals = [f[k] for f in found]
        known = [v for v in vals if v is not None]
        if len(set(known)) > 1 and len(known) < len(vals):
            bad = paths[vals.index(None)]
            raise InputError(bad, f"{label} unknown while the other photos' differ "
                                  f"({sorted(set(known))}): exposures cannot be put on one "
                                  "scale")
        if len(set(known)) > 1:
            factors.append(label)
    out = []
    for p, (t, n, iso) in zip(paths, found, strict=True):
        rel = t
        if n is not None and ref[1] is not None:
            rel *= (ref[1] / n) ** 2
        if iso is not None and ref[2] is not None:
            rel *= iso / ref[2]
        out.append(PhotoExposure(str(p), t, n, iso, rel, "exif"))
    notes.append("exposures from EXIF" + (
        f"; {' and '.join(factors)} varied: normalised to {paths[0].name}'s "
        f"f/{ref[1]:g} ISO {ref[2]:g} (t (N0/N)^2 ISO/ISO0)" if factors else
        "; one aperture and ISO"))
    return Exposures(out, notes)
