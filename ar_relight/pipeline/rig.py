"""Probe rigs: what turns a narrow probe camera through its views, and the views' list.

A :class:`RigDriver` moves the probe to (yaw, pitch) and returns once it looks there:
:class:`ManualRig` (the viewer's page asks the user to turn it and confirm), :class:`CommandRig`
(a command template run without a shell), :class:`SerialRig` (a line written to a serial
device, answered ``ok``). Angles are the rig's (``core.camera.rig_rotation``), in degrees.
"""

import os
import select
import shlex
import subprocess
import threading
import time
from pathlib import Path
from typing import Protocol

from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.validate import check_number
from ar_relight.pipeline.sources import POLL_S

# A manual rig's page says "waiting" after this long without a confirmation.
MANUAL_TIMEOUT_S = 60.0
# A rig command or a serial line has this long to report the rig in place.
RIG_TIMEOUT_S = 30.0
# The default rig: the stand-in probe bracket's views (4 yaw steps, pitch rows -52, 0, +52,
# alternate rows offset by half a step), as its recordings list them.
RIG_YAW_STEPS = 4
RIG_PITCH_DEG = (-52.0, 0.0, 52.0)


def default_rig_views(yaw_steps=RIG_YAW_STEPS, pitch_deg=RIG_PITCH_DEG):
    """(yaw_deg, pitch_deg) of every view, row by row, alternate rows offset by half a step
    (the order the bundled recording's probe sequences list their views in)."""
    step = 360.0 / yaw_steps
    return tuple(((0.5 * (r % 2) * step + k * step) % 360.0, float(p))
                 for r, p in enumerate(pitch_deg) for k in range(yaw_steps))


def parse_rig_views(text, where="rig_views"):
    """A rig's views from ``text``: ``YAW,PITCH;YAW,PITCH;...`` in degrees, or a recording
    folder (the views of its first probe sequence). Raises ParameterError naming ``where``."""
    if not str(text).strip():
        raise ParameterError(where, f"expected YAW,PITCH;YAW,PITCH;... in degrees or a "
                                    f"recording folder, got {text!r}")
    p = Path(str(text))
    if p.is_dir():
        from ar_relight.core.recording import load_recording

        try:
            rec = load_recording(p)
        except InputError as e:
            raise ParameterError(where, f"{text!r}: {e}") from None
        if not rec.probe_sequences:
            raise ParameterError(where, f"{p} has no probe sequences to take views from")
        return tuple((float(v.yaw_deg), float(v.pitch_deg))
                     for v in rec.probe_sequences[0].views)
    views = []
    for part in str(text).split(";"):
        fields = part.split(",")
        try:
            yaw, pitch = (float(f) for f in fields)
        except ValueError:
            raise ParameterError(where, f"expected YAW,PITCH;YAW,PITCH;... in degrees or a "
                                        f"recording folder, got {part.strip()!r} in "
                                        f"{text!r}") from None
        views.append((check_number(yaw, where), check_number(pitch, where, -90, 90)))
    if len(views) < 2:
        raise ParameterError(where, f"a rig needs at least 2 views, got {text!r}")
    return tuple(views)



class RigDriver(Protocol):
    """What turns a probe on its rig: :meth:`move_to` returns once the probe looks along
    (yaw, pitch) (True), or False when ``stop`` was set first; an ArRelightError when the
    rig failed (said, the view tried again)."""

    message: str  # what the rig is doing, for the page

    def move_to(self, yaw_deg, pitch_deg, stop=None, view=None) -> bool: ...

    def describe(self) -> str: ...


class ManualRig:
    """The user turns the probe: the page asks for each view and the user confirms
    (:meth:`confirm`, the viewer's ``confirm_view`` control). After ``timeout_s`` without a
    confirmation the state says the rig is waiting (it keeps waiting)."""

    def __init__(self, timeout_s=MANUAL_TIMEOUT_S):
        self.timeout_s = check_number(timeout_s, "rig_timeout", 0, lo_open=True)
        self._confirmed = threading.Event()
        self._asked = None  # (yaw, pitch, perf_counter when asked) of the view awaited
        self.message = "idle"
        self.waiting = False

    def describe(self):
        return "manual rig"

    def move_to(self, yaw_deg, pitch_deg, stop=None, view=None):
        stop = stop or threading.Event()
        self._confirmed.clear()
        t0 = time.perf_counter()
        self._asked = (yaw_deg, pitch_deg, t0)
        which = f"view {view}" if view else "the next view"
        self.message = (f"turn the probe to {which}: yaw {yaw_deg:g}°, pitch {pitch_deg:g}°, "
                        f"then confirm")
        self.waiting = False
        try:
            while not stop.is_set():
                if self._confirmed.wait(POLL_S):
                    self.message = f"{which} confirmed"
                    return True
                waited = time.perf_counter() - t0
                if waited > self.timeout_s:
                    self.waiting = True
                    self.message = (f"waiting {waited:.0f} s for {which} (yaw {yaw_deg:g}°, "
                                    f"pitch {pitch_deg:g}°) to be confirmed")
            return False
        finally:
            self._asked = None

    def confirm(self):
        """The probe is at the view asked for (the page's button); refused when no view is
        awaited."""
        asked = self._asked
        if asked is None:
            raise ParameterError("confirm_view", "no probe view is awaited now")
        self._confirmed.set()
        return {"message": f"view at yaw {asked[0]:g}°, pitch {asked[1]:g}° confirmed"}


def _fill(template, yaw_deg, pitch_deg, where):
    try:
        return template.format(yaw=f"{yaw_deg:g}", pitch=f"{pitch_deg:g}")
    except (KeyError, IndexError, ValueError) as e:
        raise ParameterError(where, f"the template may use {{yaw}} and {{pitch}} only, got "
                                    f"{template!r} ({e})") from None


class CommandRig:
    """A command turns the rig, e.g. ``"rotator --yaw {yaw} --pitch {pitch}"``: split like a
    shell would (no shell runs), each word filled with the angles in degrees, run, and its
    exit status 0 taken as "in place"."""

    def __init__(self, template, timeout_s=RIG_TIMEOUT_S):
        self.words = shlex.split(str(template))
        if not self.words:
            raise ParameterError("rig_command", f"is empty, got {template!r}")
        for w in self.words:
            _fill(w, 0.0, 0.0, "rig_command")  # a bad template is said before any view
        self.template, self.timeout_s = str(template), timeout_s
        self.message = "idle"

    def describe(self):
        return f"rig command {self.words[0]}"

    def move_to(self, yaw_deg, pitch_deg, stop=None, view=None):
        argv = [_fill(w, yaw_deg, pitch_deg, "rig_command") for w in self.words]
        self.message = f"running {shlex.join(argv)}"
        try:
            r = subprocess.run(argv, capture_output=True, text=True, timeout=self.timeout_s,
                               check=False)
        except FileNotFoundError:
            raise InputError("rig_command", f"{argv[0]!r} not found") from None
        except subprocess.TimeoutExpired:
            raise InputError("rig_command", f"{shlex.join(argv)} did not finish in "
                                            f"{self.timeout_s:g} s") from None
        if r.returncode != 0:
            said = (r.stderr or r.stdout).strip().splitlines()
            raise InputError("rig_command", f"{shlex.join(argv)} exited with status "
                                            f"{r.returncode}"
                             + (f": {said[-1]}" if said else ""))
        self.message = f"at yaw {yaw_deg:g}°, pitch {pitch_deg:g}°"
        return not (stop is not None and stop.is_set())


class SerialRig:
    """A rig on a serial line (``/dev/ttyUSB0``, opened as a file): one line written per view
    (``line_template``, e.g. ``"MOVE {yaw} {pitch}"``), then lines read until one is ``ok``
    (in place) or starts with ``err`` (refused), within ``timeout_s``. A terminal device is
    put in raw mode (no echo, no line editing) at ``baud`` when given."""

    def __init__(self, port, line_template="MOVE {yaw} {pitch}", timeout_s=RIG_TIMEOUT_S,
                 baud=None):
        _fill(line_template, 0.0, 0.0, "rig_line")
        self.port, self.line_template = str(port), str(line_template)
        self.timeout_s, self.baud = timeout_s, baud
        self._fd = None
        self._buf = b""
        self.message = "idle"

    def describe(self):
        return f"serial rig {self.port}"

    def _open(self):
        if self._fd is None:
            try:
                fd = os.open(self.port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            except OSError as e:
                raise InputError(self.port, f"cannot open the rig's serial line: "
                                            f"{e.strerror}") from None
            if os.isatty(fd):
                import termios
                import tty

                tty.setraw(fd)
                if self.baud is not None:
                    speed = getattr(termios, f"B{int(self.baud)}", None)
                    if speed is None:
                        os.close(fd)
                        raise ParameterError("rig_baud", f"not a serial speed, got "
                                                         f"{self.baud!r}")
                    attrs = termios.tcgetattr(fd)
                    attrs[4] = attrs[5] = speed
                    termios.tcsetattr(fd, termios.TCSANOW, attrs)
            self._fd = fd
        return self._fd

    def close(self):
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def move_to(self, yaw_deg, pitch_deg, stop=None, view=None):
        fd = self._open()
        line = _fill(self.line_template, yaw_deg, pitch_deg, "rig_line")
        self.message = f"sent {line!r}"
        os.write(fd, (line + "\n").encode())
        deadline = time.perf_counter() + self.timeout_s
        while stop is None or not stop.is_set():
            while b"\n" in self._buf:
                got, self._buf = self._buf.split(b"\n", 1)
                reply = got.decode(errors="replace").strip()
                if reply.lower() == "ok":
                    self.message = f"at yaw {yaw_deg:g}°, pitch {pitch_deg:g}°"
                    return True
                if reply.lower().startswith("err"):
                    raise InputError(self.port, f"the rig refused {line!r}: {reply}")
            left = deadline - time.perf_counter()
            if left <= 0:
                raise InputError(self.port, f"no 'ok' from the rig within "
                                            f"{self.timeout_s:g} s after {line!r}")
            ready, _, _ = select.select([fd], [], [], min(left, POLL_S))
            if ready:
                try:
                    chunk = os.read(fd, 4096)
                except BlockingIOError:
                    continue
                except OSError as e:  # the device went away
                    self.close()
                    raise InputError(self.port, f"serial line lost: {e.strerror}") from None
                self._buf += chunk.replace(b"\r", b"")
        return False


