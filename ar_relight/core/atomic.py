"""Atomic file writes: temporary file in the same folder, fsync, rename.

An interrupted run never leaves a half-written file under the final name, nor a temporary on
any exit it lives to handle (an exception, Ctrl-C, SIGTERM). One it does not live through
(SIGKILL, a power cut) leaves a temporary named after its host and process; the next write
into that folder removes it (:func:`sweep_stale`), never a live process's.

A path that cannot be written (a folder in its place, a file where its folder should be, a
read-only folder) is refused by :func:`check_target` before anything is written, and a file
system that takes no more (disk full, the file size limit) while the caller writes is an
:class:`~ar_relight.core.errors.InputError` naming the file, never a half-written one.
"""

import contextlib
import errno
import json
import logging
import math
import numbers
import os
import re
import secrets
import signal
import socket
import stat
import threading
import time
from pathlib import Path

from ar_relight.core.errors import ArRelightError, InputError

log = logging.getLogger(__name__)

# errnos meaning "this file system takes no more of this file": for the user to fix, not a bug.
NO_ROOM = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS})
STALE_AFTER_S = 24 * 3600  # a temporary this old is stale whatever its process id says
_HOST = re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname())[:32] or "host"
# .STEM.HOST.PID-XXXXXXXX.part.SUFFIX, X random (older, mkstemp's temporaries lack HOST.PID-)
_TEMPORARY = re.compile(
    r"\..*\.(?:(?P<host>[A-Za-z0-9-]+)\.(?P<pid>\d+)-)?[a-z0-9_]{8}\.part(?:\.[^.]*)?")
_SWEPT = set()  # folders this process swept: what is stale there was left by earlier ones


def check_target(path, what="the file"):
    """Refuse a file path that cannot be written atomically, before any work is done.

    Cheap (a few ``stat`` calls, and one empty temporary created and removed at once in the
    folder, or in the nearest one above it that exists): a folder is proved writable by
    creating the file itself, since ``access`` can say yes where creating then fails (``/proc``
    as root). Every atomic writer runs it first, and a command may run it on its outputs
    before it starts.

    Parameters
    ----------
    path : str or Path, the file to be written.
    what : which file it is, for the message: ``"--out"``, ``"the transfer file"``.

    Returns
    -------
    Path

    Raises
    ------
    InputError
        Named ``path``: it is an existing folder, or another thing than a regular file (a
        device, a pipe: the rename would replace it); its folder is a file, or cannot be
        created, or is not writable (permissions, a read-only file system).
    """
    path = Path(path)
    if os.path.isdir(path):
        problem = "it is an existing folder"
    elif os.path.exists(path) and not os.path.isfile(path):
        problem = "it exists and is not a regular file (writing would replace it)"
    else:
        problem = _folder_problem(path.parent, writable=True, probe=path.name)
    if problem is not None:
        raise InputError(path, f"cannot write {what}: {problem}")
    return path


def check_folder(folder, what="the folder", writable=True):
    """Refuse a folder that files cannot be written into (``writable``) or that is not a
    folder at all, before any work; a missing one is fine if it can be created.

    Returns the folder as a Path; raises :class:`InputError` named ``folder``, its problem
    saying ``what`` it is (``"AR_RELIGHT_CACHE"``)."""
    folder = Path(folder)
    problem = _folder_problem(folder, writable)
    if problem is not None:
        raise InputError(folder, f"cannot write into {what}: {problem}")
    return folder


def _folder_problem(folder, writable, probe=None):
    """What stops files being created in ``folder`` (made first if missing), or None; with
    ``probe`` (a file name), a temporary named after it is created and removed in the
    nearest existing folder to prove it."""
    existing = next((p for p in (folder, *folder.parents) if os.path.exists(p)), None)
    if existing is None:
        return "none of the folders above it exists"
    if os.path.isfile(existing):
        return f"{existing} is a file, not a folder"
    if not os.path.isdir(existing):
        return f"{existing} is not a folder"
    why = _unwritable(existing) if writable else None
    if why is None and probe is not None:
        why = _cannot_create(Path(existing) / probe)
    if why is None:
        return None
    if existing == folder:
        return f"folder {folder} is not writable ({why})"
    return f"folder {folder} cannot be created: {existing} is not writable ({why})"


def _unwritable(folder):
    """Why no file can be created in the existing ``folder`` (a phrase), or None.

    ``access`` answers for this process as the kernel will: as root, permission bits do not
    stop it, a read-only mount or an immutable folder does."""
    if os.access(folder, os.W_OK | os.X_OK):
        return None
    with contextlib.suppress(OSError):
        if os.statvfs(folder).f_flag & os.ST_RDONLY:
            return "read-only file system"
    return "permission denied"


def _cannot_create(path):
    """Why ``path``'s temporary cannot be created (a phrase), or None once one was created
    and removed again."""
    names = []
    try:
        _create_temporary(path, names)
    except OSError as e:
        return (e.strerror or str(e)).lower()
    finally:
        for name in names:
            with contextlib.suppress(OSError):
                name.unlink(missing_ok=True)
    return None


@contextlib.contextmanager
def atomic_path(path, what="the file"):
    """Yield a temporary path next to ``path``; rename it onto ``path`` on success.

    The temporary name keeps the suffix, so writers that choose the format by extension
    (OpenCV, OpenEXR) behave as for the final name. It is removed on any exit, Ctrl-C and
    SIGTERM included; the folder's stale temporaries are swept first (:func:`sweep_stale`).
    A writer's error raised while an interrupt unwound it is raised as that interrupt.

    Raises
    ------
    InputError
        Before anything is written, from :func:`check_target` (``what`` names the file in
        the message); or when the file system takes no more of the file (disk full, the file
        size limit, read-only): the writer's own error says so, or it stopped without one
        (OpenCV's FileStorage does) and the file cannot grow.
    """
    path = check_target(path, what)
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale(path.parent)
    names = []  # the temporary's name, known before the file exists (see _create_temporary)
    try:
        try:
            tmp = _create_temporary(path, names)
        except OSError as e:  # the check above created one: the folder changed since
            raise InputError(path, f"cannot write {what}: {e.strerror or e}") from e
        try:
            yield tmp
        except Exception as e:
            interrupt = _interrupt_behind(e)
            if interrupt is not None:
                raise interrupt from None
            if isinstance(e, ArRelightError):
                raise  # already says what is wrong
            full = _full_error(path, what, tmp, e)
            if full is None:
                raise
            raise full from e
        _commit(tmp, path, what)
    finally:
        for name in names:
            with contextlib.suppress(OSError):
                name.unlink(missing_ok=True)  # after the rename there is nothing to remove


@contextlib.contextmanager
def interrupts_deferred():
    """Hold Ctrl-C and SIGTERM (where they raise ``KeyboardInterrupt``, as in the CLI) until
    the block ends, then raise it: for a short section of code that cannot be interrupted
    cleanly (``np.savez``'s zip file, interrupted inside, leaves errors and "Exception
    ignored" lines behind). Only the main thread receives them: elsewhere this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    held = [s for s in (signal.SIGINT, signal.SIGTERM)
            if signal.getsignal(s) is signal.default_int_handler]
    previous = {s: signal.signal(s, lambda signum, frame: caught.append(signum)) for s in held}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if caught:
            raise KeyboardInterrupt


def _interrupt_behind(error):
    """The Ctrl-C (or SIGTERM, as the CLI handles it) that ``error`` was raised while handling,
    or None. A writer's clean-up can fail on the state the interrupt left (``np.savez``'s zip
    file refuses to close with an entry half written), and its error would hide the interrupt:
    the user stopped the run, and is told so."""
    seen = 0
    while error is not None and seen < 32:
        if isinstance(error, KeyboardInterrupt):
            return error
        error, seen = error.__context__, seen + 1
    return None


def _create_temporary(path, names):
    """Create ``path``'s temporary and return it: hidden, in its folder, named after this host
    and process (so a sweeper can tell whether its writer lives), the final suffix kept, with
    the mode any new file gets (the umask applies; mkstemp's 0600 would make outputs private).

    Each name is appended to ``names`` before the file is created under it: an interrupt
    landing anywhere (even between the creation and the return) leaves the caller knowing
    what to remove. A name another file already has is taken off again and another drawn."""
    for _ in range(100):
        tmp = path.parent / (f".{path.stem}.{_HOST}.{os.getpid()}-{secrets.token_hex(4)}"
                             f".part{path.suffix}")
        names.append(tmp)
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666))
        except FileExistsError:
            names.pop()  # not ours: never removed
            continue
        return tmp
    raise FileExistsError(errno.EEXIST, "no free temporary name", str(path.parent))


def _commit(tmp, path, what):
    """fsync ``tmp``, rename it onto ``path``, fsync the folder (so the rename survives a
    power cut); a file that cannot grow was cut short by a full disk: refused."""
    full = _full_error(path, what, tmp)
    if full is not None:
        raise full
    try:
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError as e:
        if e.errno not in NO_ROOM:
            raise
        raise InputError(path, f"cannot write {what}: {e.strerror}") from e
    with contextlib.suppress(OSError):  # some file systems cannot fsync a folder
        fd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _full_error(path, what, tmp, error=None):
    """The :class:`InputError` for a file system that takes no more of ``tmp``: ``error``'s
    errno says so, or ``tmp`` cannot grow by a byte; None when neither."""
    if isinstance(error, OSError) and error.errno in NO_ROOM:
        reason = error.strerror or os.strerror(error.errno)
    else:
        reason = cannot_grow(tmp)
    return None if reason is None else InputError(path, f"cannot write {what}: {reason}")


def cannot_grow(path):
    """Why the file ``path`` cannot take one more byte (``"No space left on device"``,
    ``"File too large"``, ``"Read-only file system"``), or None when it can. The byte is
    taken back: the file is left as it was."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND)
    except OSError as e:
        return e.strerror if e.errno in NO_ROOM else None
    try:
        size = os.fstat(fd).st_size
        os.write(fd, b"\0")
        os.ftruncate(fd, size)
    except OSError as e:
        return e.strerror if e.errno in NO_ROOM else None
    finally:
        os.close(fd)
    return None


def sweep_stale(folder):
    """Remove the temporaries in ``folder`` that no live writer owns: their process (named in
    the name, on this host) has exited, or they are older than ``STALE_AFTER_S`` (another
    host's, or from before temporaries were named after their process). Best effort, once per
    folder per process; returns the number removed."""
    key = os.path.abspath(folder)
    if key in _SWEPT:
        return 0
    _SWEPT.add(key)
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return 0
    now, removed = time.time(), 0
    for entry in entries:
        if not _stale(entry, now):
            continue
        try:
            os.unlink(entry.path)
        except OSError as e:
            log.debug("cannot remove stale %s: %s", entry.path, e)
            continue
        log.info("removed %s, left by an interrupted run", entry.path)
        removed += 1
    return removed


def _stale(entry, now):
    """Whether ``entry`` (an ``os.DirEntry``) is a temporary whose writer is gone."""
    m = _TEMPORARY.fullmatch(entry.name)
    if m is None:
        return False
    try:
        st = entry.stat(follow_symlinks=False)
    except OSError:
        return False
    if not stat.S_ISREG(st.st_mode):
        return False
    if m["pid"] is not None and m["host"] == _HOST and not process_alive(int(m["pid"])):
        return True
    return now - st.st_mtime > STALE_AFTER_S


def process_alive(pid):
    """Whether process ``pid`` runs on this machine (a zombie has exited: only its status is
    left for its parent). A reused id reads as alive: its temporaries wait out the age."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's: it exists
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    except OSError:
        return True
    return not fields or fields[0] != "Z"


def npz_bytes(arrays, meta):
    """The bytes of an ``.npz`` holding ``arrays`` (name -> array, no objects) and ``meta``
    (JSON, stored as the string array ``meta``): what the tools' NumPy files hold, read back
    with ``allow_pickle=False``. ``np.savez`` cannot be interrupted cleanly (its zip file's
    clean-up raises over the interrupt), so Ctrl-C and SIGTERM wait for it, a moment."""
    import io

    import numpy as np

    buf = io.BytesIO()
    with interrupts_deferred():
        np.savez(buf, meta=np.array(json.dumps(meta)), **arrays)
    return buf.getvalue()


def write_bytes(path, data):
    """Write ``data`` (bytes) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)


def write_text(path, text):
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes(path, text.encode("utf-8"))


def finite_json(value):
    """A copy of ``value`` that strict JSON holds: every NaN or infinite number becomes None
    (JSON's null: "no value"), NumPy numbers and arrays become Python ones. A ratio over an
    empty or black region has no value; it must not reach a file as ``NaN``, which is not
    JSON and which many readers refuse."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_json(v) for v in value]
    if hasattr(value, "tolist"):
        return finite_json(value.tolist())
    return value


def write_json(path, obj):
    """Write ``obj`` as indented, strict JSON to ``path`` atomically: through
    :func:`finite_json`, so no output file ever holds ``NaN`` or ``Infinity``."""
    write_text(path, json.dumps(finite_json(obj), indent=1, sort_keys=False,
                                allow_nan=False) + "\n")
