"""The lighting worker: probe views and sequences in, immutable lighting versions out.

One thread of its own takes jobs in order from a queue and publishes each new lighting as a
:class:`LightingState` whose arrays are never written again, so the video loop can take the
newest one between frames and no frame ever mixes two lightings.

Jobs:

- ``view``: one view of a sequence whose exposures are all in: decode and merge it now,
  while the rest of the sequence is still being taken (live sessions).
- ``sequence``: a sequence is complete: merge what is not merged yet, assemble the map, ask
  the light monitor whether the light changed (not changed: nothing rebuilt, said in the log
  and the events), then lighting grid → per-vertex radiance → shadow ratios.
- ``env``: a given environment map (an EXR probe), treated like a captured one.
- ``transfer_coeffs``: shade the last lighting again with another number of transfer
  coefficients per vertex.

A ``force``\\ d job (a recapture asked for by the user) is rebuilt even when the monitor sees
no change. With ``keep_going`` (live), a job that fails is reported in :attr:`status` and the
events, and the last good lighting stays; without it (replay), the error is raised to the
caller of :meth:`latest`.
"""

import logging
import queue
import threading
import time
from dataclasses import dataclass

import numpy as np

from ar_relight.capture import load_sequence
from ar_relight.capture.bracket import load_view
from ar_relight.core.errors import ArRelightError
from ar_relight.envmap import LightMonitor

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LightingState:
    """One published lighting: every array is new, never written again."""

    version: int
    sequence: str
    radiance: np.ndarray  # (V, 3) float32 per-vertex outgoing radiance, scene-linear
    shadow: np.ndarray | None  # (M,) float32 plane shadow ratios, None without a plane
    available_wall: float  # perf_counter time its input became available
    timings_ms: dict
    reason: str = ""
    env: np.ndarray | None = None  # (H, 2H, 3) float32 the map it was built from
    transfer_coeffs: int | None = None  # per vertex, shaded with; None: every stored one


class LightingWorker:
    """Builds lighting on a thread of its own (see the module docstring).

    Parameters
    ----------
    probe_capture : capture.ProbeCapture, or None when only ``env`` jobs come.
    relighter : relight.paper.GridRelighter (``lighting``, ``shade``,
        ``set_transfer_coeffs``, ``transfer_coeffs``).
    shadow : relight.shadow.ShadowRatio or None (no support plane).
    keep_going : bool, report failed jobs and keep the last lighting instead of raising.
    on_publish : callable(LightingState) or None, called on the worker's thread after each
        new lighting is published (work that should not fall on the video loop).
    """

    def __init__(self, probe_capture, relighter, shadow, keep_going=False, on_publish=None):
        self.capture, self.relighter, self.shadow = probe_capture, relighter, shadow
        self.keep_going, self.on_publish = keep_going, on_publish
        self.monitor = LightMonitor()
        self.events = []
        self.status = {"status": "idle", "message": "waiting for the first probe sequence"}
        self.building = False
        self._latest = None
        self._version = 0
        self._views = {}  # sequence key -> {view index: (Bracket, MergeResult)}
        self._last_lighting = None  # the newest lighting.Lighting, to shade it again
        self._lock = threading.Lock()
        self._queue = queue.Queue()
        self._error = None
        self._thread = threading.Thread(target=self._run, name="lighting", daemon=True)
        self._thread.start()

    # -- jobs -------------------------------------------------------------------------------

    def submit(self, sequence, available=None, key=None, force=False, reason=None):
        """A complete probe sequence (``core.recording.ProbeSequence``), available since
        ``available`` (perf_counter; default now)."""
        self._put("sequence", key or sequence.id, sequence, available, force=force,
                  reason=reason)

    def submit_view(self, sequence, index, key=None, available=None):
        """View ``index`` of ``sequence`` has all its exposures: merge it ahead of time."""
        self._put("view", key or sequence.id, sequence, available, index=index)

    def submit_env(self, env, label, available=None, force=False, reason=None):
        """An environment map (H, 2H, 3) float32, scene-linear, world frame."""
        self._put("env", label, env, available, force=force, reason=reason)

    def set_transfer_coeffs(self, k):
        """Shade the last lighting again with each vertex's ``k`` largest transfer
        coefficients (None: every stored one); later lightings are shaded so too."""
        self._put("transfer_coeffs", transfer_coeffs_text(k), k, None)

    def _put(self, kind, key, payload, available, **kw):
        available = time.perf_counter() if available is None else available
        self._queue.put((kind, key, payload, available, kw))

    # -- results ----------------------------------------------------------------------------

    def latest(self):
        if self._error is not None:
            raise self._error
        with self._lock:
            return self._latest

    def drain(self):
        """Wait until every submitted job is done."""
        self._queue.join()
        if self._error is not None:
            raise self._error

    def close(self, timeout=None):
        self._queue.put(None)
        self._thread.join(timeout)

    # -- the thread -------------------------------------------------------------------------

    def _run(self):
        while (item := self._queue.get()) is not None:
            kind, key, payload, available, kw = item
            try:
                if kind == "view":
                    self._merge_view(key, payload, kw["index"])
                else:
                    self.building = True
                    self._build(kind, key, payload, available, **kw)
            except Exception as e:
                self._views.pop(key, None)
                if not self.keep_going:
                    self._error = e
                else:
                    self._failed(kind, key, e)
            finally:
                self.building = False
                self._queue.task_done()
        self._queue.task_done()

    def _failed(self, kind, key, e):
        if not isinstance(e, ArRelightError):  # a bug, not bad input: keep its traceback
            log.error("lighting job %s %s failed", kind, key, exc_info=e)
        with self._lock:
            kept = self._latest.version if self._latest is not None else None
        keeping = f"keeping lighting v{kept}" if kept else "no lighting yet"
        msg = f"{key}: {e}; {keeping}"
        log.warning("probe failed: %s", msg)
        self.status = {"status": "failing", "message": msg}
        self.events.append({"sequence": key, "failed": str(e), "version": None,
                            "latency_ms": None, "first_frame": None})

    def _merge_view(self, key, seq, index):
        op_views = self._views.setdefault(key, {})
        bracket = load_view(seq.views[index])
        # The operator needs every view's angles: all of them are in the manifest.
        op = self.capture.operator(_rig_brackets(seq, bracket), f"probe sequence {seq.id}")
        op_views[index] = (bracket, self.capture.merge_view(bracket, op))
        self.status = {"status": "building",
                       "message": f"{key}: view {len(op_views)} of {len(seq.views)} merged"}

    def _build(self, kind, key, payload, available, force=False, reason=None):
        t, t0 = {}, time.perf_counter()
        if kind == "transfer_coeffs":
            self._reshade(payload, available, t0)
            return
        if kind == "env":
            env, label = np.asarray(payload, np.float32), key
        else:
            seq, label = payload, key
            done = self._views.pop(key, {})
            todo = [i for i in range(len(seq.views)) if i not in done]
            brackets = {i: b for i, (b, _) in done.items()}
            if len(todo) == len(seq.views):
                brackets.update(enumerate(load_sequence(seq)))
            else:
                brackets.update({i: load_view(seq.views[i]) for i in todo})
            t["decode_ms"] = (time.perf_counter() - t0) * 1e3
            cap = self.capture.capture([brackets[i] for i in range(len(seq.views))],
                                       f"probe sequence {seq.id}",
                                       merged={i: m for i, (_, m) in done.items()})
            env = cap.env
            t["merged_ahead"] = len(done)
        t1 = time.perf_counter()
        t["capture_ms"] = (t1 - t0) * 1e3
        change = self.monitor.update(env)
        t2 = time.perf_counter()
        t["monitor_ms"] = (t2 - t1) * 1e3
        event = {"sequence": label, "available_wall": available, "timings_ms": t,
                 "relative_change": change.relative_change, "version": None,
                 "latency_ms": None, "first_frame": None}
        if not change.changed and not force:
            event["skipped"] = (f"light changed by {change.relative_change:.2%} "
                                f"(threshold {change.threshold:.0%}): no relighting")
            log.info("%s: %s", label, event["skipped"])
            self.events.append(event)
            self.status = {"status": "ok", "message": f"{label}: {event['skipped']}"}
            return
        lighting = self.relighter.lighting(env)
        t3 = time.perf_counter()
        radiance = self.relighter.shade(lighting)
        t4 = time.perf_counter()
        ratio = self.shadow.ratio(env) if self.shadow is not None else None
        t5 = time.perf_counter()
        t.update(lighting_ms=(t3 - t2) * 1e3, shade_ms=(t4 - t3) * 1e3,
                 shadow_ms=(t5 - t4) * 1e3, total_ms=(t5 - t0) * 1e3)
        why = reason or ("light changed" if change.changed else "forced")
        state = self._publish(label, radiance, ratio, available, t, why, env, lighting)
        event["version"] = state.version
        event["reason"] = why
        self.events.append(event)
        log.info("%s: lighting v%d (%s) ready %.0f ms after its input was available "
                 "(capture %.0f, lighting %.0f, shading %.0f, shadow %.0f)", label,
                 state.version, why, (t5 - available) * 1e3, t["capture_ms"],
                 t["lighting_ms"], t["shade_ms"], t["shadow_ms"])

    def _reshade(self, k, available, t0):
        self.relighter.set_transfer_coeffs(k)
        why = transfer_coeffs_text(k)
        with self._lock:
            last = self._latest
        if last is None or self._last_lighting is None:
            self.status = {"status": "ok", "message": why}
            return
        radiance = self.relighter.shade(self._last_lighting)
        t = {"shade_ms": (time.perf_counter() - t0) * 1e3}
        t["total_ms"] = t["shade_ms"]
        state = self._publish(last.sequence, radiance, last.shadow, available, t, why,
                              last.env, self._last_lighting)
        self.events.append({"sequence": last.sequence, "available_wall": available,
                            "timings_ms": t, "version": state.version, "reason": why,
                            "latency_ms": None, "first_frame": None})
        log.info("lighting v%d: %s (shading %.0f ms)", state.version, why, t["shade_ms"])

    def _publish(self, label, radiance, ratio, available, timings, reason, env, lighting):
        self._version += 1
        self._last_lighting = lighting
        state = LightingState(self._version, label, radiance, ratio, available, timings,
                              reason, env, self.relighter.transfer_coeffs)
        with self._lock:
            self._latest = state
        self.status = {"status": "ok", "message": f"lighting v{state.version} from {label}"}
        if self.on_publish is not None:
            self.on_publish(state)
        return state


def transfer_coeffs_text(k):
    """How a number of transfer coefficients per vertex is said in reasons and messages."""
    return f"transfer coefficients per vertex: {'all' if k is None else k}"


def _rig_brackets(seq, bracket):
    """Stand-ins for every view of ``seq`` with its angles and ``bracket``'s frame size:
    all that :meth:`ProbeCapture.operator` reads."""
    from types import SimpleNamespace

    return [SimpleNamespace(yaw_deg=float(v.yaw_deg), pitch_deg=float(v.pitch_deg),
                            shape=bracket.shape) for v in seq.views]
