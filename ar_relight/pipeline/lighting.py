"""The lighting worker: probe views and sequences in, immutable lighting versions out.

One thread of its own takes jobs in order from a queue and publishes each new lighting as a
:class:`LightingState` whose arrays are never written again, so the video loop can take the
newest one between frames and no frame ever mixes two lightings.

Jobs:

- ``view``: one view of a sequence whose exposures are all in: decode and merge it now,
  while the rest of the sequence is still being taken (live sessions).
- ``sequence``: a sequence is complete: merge what is not merged yet, assemble the map, ask
  the light monitor whether the light changed (not changed: nothing rebuilt, said in the log
  and the events), then the rebuild (below).
- ``env``: a given environment map (an EXR probe), treated like a captured one.
- ``budget``: the relighter's budget changed (``set_budget``): the last lighting is shaded
  again where the method keeps it valid (``budget_keeps_lighting``), else the lighting is
  computed again from the last prepared map.
- ``table``: the table's albedo was found (``set_table_albedo``, from the AR frames): the
  bounce is applied again to the newest direct radiance, published as a new version.

*Bounce*: with an ``interreflection`` (:class:`ar_relight.relight.bounce.Interreflection`),
every shading's direct radiance and the shadow ratio go through its ``apply`` before they
are published (any method: it only reads the radiance), and each version says the table
irradiance of its map (``LightingState.table_irradiance``, what the albedo estimate divides
by). Without one, nothing of this runs: the versions are the relighter's shading as it is.

*Rebuild*: ``prepared = relighter.prepare(env)`` once, the shadow ratios once from it, then for
each of ``relighter.fidelities`` (coarse first, the method's exact one last) lighting →
per-vertex radiance → a published version, so the object follows a change of light at the
coarse version's cost and reaches full accuracy after.

*Superseded*: sequence and env jobs say the light is as in their map. A newer one makes every
older one stale: queued ones are dropped unrun (views of their sequences too), and a rebuild
already running stops before its next stage (a budget job's too, once its budget is set); each
is logged and recorded as an event with ``superseded``. Versions are published in the order of
their maps, never going back to an older one. A rebuild stopped before its last version leaves
the next light job owed a rebuild even if the monitor finds it unchanged: otherwise the coarse
version would stay.

A ``force``\\ d job (a recapture asked for by the user) is rebuilt even when the monitor sees
no change; a newer job that supersedes it while queued is forced in its place. With
``keep_going`` (live), a job that fails is reported in :attr:`status` and the events, and the
last good lighting stays; without it (replay), the error is raised to the caller of
:meth:`latest`.

Events (:attr:`events`, one dict per light or budget job): ``sequence``, ``method``,
``reason``, ``timings_ms`` (stages, ms), ``version`` (the first version it published, None:
none), ``full_version`` (the last fidelity's), ``versions`` (per published version:
``version``, ``fidelity``, ``budget``, ``ready_ms`` from the input's availability to its
publication, ``lighting_ms``, ``shade_ms``, and once shown ``first_frame`` and ``latency_ms``),
``latency_ms`` / ``first_frame`` (the first frame showing any of its versions) and
``full_latency_ms`` / ``full_first_frame`` (the first showing the full one), filled by the
caller through :meth:`LightingWorker.shown`; and ``skipped``, ``superseded`` or ``failed``
where it says so.
"""

import functools
import logging
import threading
import time
from dataclasses import dataclass

import numpy as np

from ar_relight.core.errors import ArRelightError
from ar_relight.envmap import LightMonitor
from ar_relight.pipeline.lighting_events import EventLog, version_list
from ar_relight.pipeline.lighting_jobs import Job, JobQueue, Superseded
from ar_relight.pipeline.probe_maps import ProbeMaps
from ar_relight.pipeline.shading import Shading
from ar_relight.relight.methods import METHODS

log = logging.getLogger(__name__)


# The reason of a version bounced again once the table's albedo was found: the same light,
# not a change of it (benchmarks of the light's latency leave these out).
TABLE_REASON = "table albedo"


def is_rebounce(event):
    """Whether a worker event is the table's albedo applied again, not a change of light."""
    return str(event.get("reason", "")).startswith(TABLE_REASON)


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
    method: str = ""  # the relighter's method name
    fidelity: str = ""  # which of the method's lighting versions (``relighter.fidelities``)
    budget: int | None = None  # the relighter's budget it was shaded with; None: all
    # (3,) float64 unshadowed irradiance of an up-facing table point from its map, with a
    # bounce (None without): what the table albedo's estimate divides by
    table_irradiance: np.ndarray | None = None
    # (H, 2H, 3) float32 the probe's own map before the parallax (``env`` itself without one):
    # what the camera scale (pipeline.camera_scale) reads the table in
    probe_env: np.ndarray | None = None


class LightingWorker:
    """Builds lighting on a thread of its own (see the module docstring).

    Parameters
    ----------
    probe_capture : capture.ProbeCapture, or None when only ``env`` jobs come.
    relighter : a relighter of :mod:`ar_relight.relight.methods` (``prepare``,
        ``fidelities``, ``lighting``, ``shade``, ``budget``, ``set_budget``,
        ``budget_keeps_lighting``, ``name``).
    shadow : relight.shadow.ShadowRatio or None (no support plane).
    keep_going : bool, report failed jobs and keep the last lighting instead of raising.
    on_publish : callable(LightingState) or None, called on the worker's thread after each
        new lighting is published (work that should not fall on the video loop).
    interreflection : :class:`ar_relight.relight.bounce.Interreflection` or None: the bounce
        applied after every shading; the worker listens to its table albedo.
    parallax : :class:`ar_relight.envmap.Parallax` or None: every input map is moved with it
        from the probe's position to the object's before anything else sees it (the monitor,
        the relighter, the viewer's map).
    """

    def __init__(self, probe_capture, relighter, shadow, keep_going=False, on_publish=None,
                 interreflection=None, parallax=None):
        self.capture, self.relighter, self.shadow = probe_capture, relighter, shadow
        self.parallax = parallax  # envmap.Parallax: the probe's maps moved to the object
        self._maps = ProbeMaps(probe_capture, parallax)  # the capture step
        self._shading = Shading(relighter, shadow, interreflection)  # the shading steps
        self.keep_going, self.on_publish = keep_going, on_publish
        self.interreflection = interreflection
        self._direct = None  # (direct radiance, direct shadow ratio) of the newest version
        if interreflection is not None:
            interreflection.listeners.append(self.set_table_albedo)
        self.monitor = LightMonitor()
        self.status = {"status": "idle", "message": "waiting for the first probe sequence"}
        self.building = False
        self._latest = None
        self._version = 0
        self._views = self._maps.views  # sequence key -> its map summed view by view
        self._last = None  # (prepared map, lighting) of the newest version, to build again
        self._owed = None  # why the next light job is rebuilt even if unchanged, or None
        self._lock = threading.Lock()  # the latest state and the events' shown fields
        self._log = EventLog(relighter, self._lock)
        self._queue = JobQueue()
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

    def set_budget(self, value):
        """The relighter's budget (its method's ``budget``, e.g. the paper's transfer
        coefficients per vertex, SH's order, Ng 2003's k; None: all) from now on: the last
        lighting is shaded again, or computed again where the budget changes it; later
        lightings use it too. Checked by the caller (``Method.check_budget``)."""
        self._put("budget", budget_text(self.relighter, value), value, None)

    def set_table_albedo(self, rho):
        """The table's albedo ((3,) or (M, 3), already the interreflection's) was found: the
        newest direct radiance is bounced again with it and published."""
        rho = np.asarray(rho)
        shown = ", ".join(f"{v:.3f}" for v in (rho if rho.ndim == 1 else np.median(rho, 0)))
        self._put("table", f"{TABLE_REASON} {shown}", rho, None)

    def _put(self, kind, key, payload, available, **kw):
        available = time.perf_counter() if available is None else available
        self._queue.put(Job(kind, key, payload, available, **kw))

    # -- results ----------------------------------------------------------------------------

    def latest(self):
        if self._error is not None:
            raise self._error
        with self._lock:
            return self._latest

    @property
    def events(self):
        """One dict per light or budget job (see the module docstring)."""
        return self._log.events

    def shown(self, version, frame, t_shown):
        """Version ``version`` was first shown in ``frame`` at ``t_shown`` (perf_counter): its
        entry's and its event's latencies are filled once (:meth:`EventLog.shown`). Returns
        its latency (ms from its input's availability), None if already known or the version
        is not (or no longer) recorded."""
        return self._log.shown(version, frame, t_shown)

    def drain(self):
        """Wait until every submitted job is done (or dropped)."""
        self._queue.join()
        if self._error is not None:
            raise self._error

    def close(self, timeout=None):
        self._queue.put(Job("close", "", None, 0.0))
        self._thread.join(timeout)

    # -- the thread -------------------------------------------------------------------------

    def _run(self):
        while True:
            job, dropped = self._queue.take()
            try:
                self._report_dropped(dropped)
                if job.kind == "close":
                    return
                if job.kind == "view":
                    self.status = {"status": "building", "message": self._maps.merge_view(
                        job.key, job.payload, job.index)}
                else:
                    self.building = True
                    self._build(job)
            except Exception as e:
                self._views.pop(job.key, None)
                if not self.keep_going:
                    self._error = e
                else:
                    self._failed(job, e)
            finally:
                self.building = False
                self._queue.done()

    def _report_dropped(self, dropped):
        for job, by in dropped:
            self._views.pop(job.key, None)
            if job.kind == "view":
                continue
            why = f"by {by}: dropped before it started"
            log.info("%s: superseded %s", job.key, why)
            self._log.add(job.key, job.available, {}, superseded=why)

    def _failed(self, job, e):
        if not isinstance(e, ArRelightError):  # a bug, not bad input: keep its traceback
            log.error("lighting job %s %s failed", job.kind, job.key, exc_info=e)
        with self._lock:
            kept = self._latest.version if self._latest is not None else None
        keeping = f"keeping lighting v{kept}" if kept else "no lighting yet"
        msg = f"{job.key}: {e}; {keeping}"
        log.warning("probe failed: %s", msg)
        self.status = {"status": "failing", "message": msg}
        if job.event is None:
            job.event = self._log.add(job.key, job.available, {})
        job.event["failed"] = str(e)

    def _check(self, job, stage):
        """Raise :class:`Superseded` when a light job newer than ``job`` was submitted."""
        if job.serial < self._queue.newest:
            raise Superseded(stage)

    def _build(self, job):
        t, t0 = {}, time.perf_counter()
        t["queued_ms"] = (t0 - job.available) * 1e3  # behind earlier jobs (the last view's)
        if job.kind == "budget":
            self._rebudget(job, t, t0)
            return
        if job.kind == "table":
            self._retable(job, t, t0)
            return
        try:
            raw, env = self._maps.input_map(job, t, t0)
            self._check(job, "the light monitor")
            t1 = time.perf_counter()
            change = self.monitor.update(env)
            t["monitor_ms"] = (time.perf_counter() - t1) * 1e3
            job.event = self._log.add(job.key, job.available, t,
                                      relative_change=change.relative_change)
            if not change.changed and not job.force and self._owed is None:
                self._skipped(job, change)
                return
            why = job.reason or ("light changed" if change.changed else
                                 "forced" if job.force else self._owed)
            job.event["reason"] = why
            self._rebuild(job, env, t, t0, why, raw)
        except Superseded as s:
            self._superseded(job, t, t0, str(s))

    def _skipped(self, job, change):
        ev = job.event
        ev["skipped"] = (f"light changed by {change.relative_change:.2%} "
                         f"(threshold {change.threshold:.0%}): no relighting")
        log.info("%s: %s", job.key, ev["skipped"])
        self.status = {"status": "ok", "message": f"{job.key}: {ev['skipped']}"}

    def _rebuild(self, job, env, t, t0, why, probe_env):
        """prepare → shadow ratios → each fidelity's lighting, shading and version."""
        self._owed = f"rebuilt after the superseded {job.key}"  # until the full version
        prepared = self._shading.prepare(env, t)
        self._check(job, "the shadow")
        ratio = self._shading.ratio(prepared, t)
        self._versions(job, prepared, ratio, env, t, t0, why, probe_env)
        self._owed = None
        ev = job.event
        log.info("%s: lighting %s (%s, %s) ready %.0f ms after its input was available "
                 "(capture %.0f, prepare %.0f, shadow %.0f, %s)", job.key,
                 version_list(ev), self.relighter.name, why,
                 ev["versions"][-1]["ready_ms"], t.get("capture_ms", 0.0), t["prepare_ms"],
                 t["shadow_ms"], ", ".join(f"{e['fidelity']} lighting {e['lighting_ms']:.0f} "
                                           f"+ shading {e['shade_ms']:.0f}"
                                           for e in ev["versions"]))

    def _versions(self, job, prepared, ratio, env, t, t0, why, probe_env):
        """A version per fidelity of the relighter, coarse first, from ``prepared``."""
        t["lighting_ms"] = t["shade_ms"] = 0.0
        for fid in self.relighter.fidelities:
            lighting, radiance, times = self._shading.fidelity(
                prepared, fid, t, functools.partial(self._check, job))
            radiance, shown, e_up = self._bounced(radiance, prepared, ratio, t, times, fid)
            t["total_ms"] = (time.perf_counter() - t0) * 1e3
            self._publish(job, radiance, shown, t, why, env, prepared, lighting, times, e_up,
                          probe_env)

    def _bounced(self, direct, prepared, ratio, t, times, fid):
        """What to publish for a shading's ``direct`` radiance (:meth:`Shading.bounce`); the
        direct light is kept, to be bounced again once the table's albedo is found."""
        self._direct = (direct, ratio)
        return self._shading.bounce(direct, prepared, ratio, t, times, fid)

    def _superseded(self, job, t, t0, stage):
        why = f"by {self._queue.newest_key} before {stage}"
        t["total_ms"] = (time.perf_counter() - t0) * 1e3
        if job.event is None:
            job.event = self._log.add(job.key, job.available, t)
        job.event["superseded"] = why
        log.info("%s: superseded %s (%s)", job.key, why,
                 f"published {version_list(job.event)}" if job.event["versions"]
                 else "nothing published")
        self.status = {"status": "building", "message": f"{job.key}: superseded {why}"}

    def _rebudget(self, job, t, t0):
        """The budget job: set it, then shade the last lighting again (or compute it again
        from the last prepared map), unless a newer light job will build it anyway."""
        r, why = self.relighter, job.key
        r.set_budget(job.payload)
        with self._lock:
            last = self._latest
        if last is None or self._last is None:
            self.status = {"status": "ok", "message": why}
            return
        job.event = self._log.add(last.sequence, job.available, t, reason=why)
        prepared, lighting = self._last
        ratio = self._direct[1] if self._direct is not None else last.shadow
        try:
            if not r.budget_keeps_lighting:
                self._owed = f"rebuilt after the superseded change of budget ({why})"
                self._versions(job, prepared, ratio, last.env, t, t0, why, last.probe_env)
                self._owed = None
            else:
                self._check(job, "shading")
                radiance = r.shade(lighting)
                t["shade_ms"] = (time.perf_counter() - t0) * 1e3
                times = {"lighting_ms": 0.0, "shade_ms": t["shade_ms"]}
                radiance, shown, e_up = self._bounced(radiance, prepared, ratio, t, times,
                                                      lighting.fidelity)
                t["total_ms"] = (time.perf_counter() - t0) * 1e3
                self._publish(job, radiance, shown, t, why, last.env, prepared, lighting,
                              times, e_up, last.probe_env)
        except Superseded as s:
            self._superseded(job, t, t0, str(s))
            return
        log.info("lighting %s: %s (%s %.0f ms)", version_list(job.event), why,
                 "shading" if r.budget_keeps_lighting else "lighting and shading",
                 t["total_ms"])

    def _retable(self, job, t, t0):
        """The table job: the newest direct radiance bounced again with the table albedo
        found (the interreflection holds it already), unless a newer light job will."""
        with self._lock:
            last = self._latest
        if last is None or self._last is None or self._direct is None or \
                self.interreflection is None:
            log.info("%s: used from the next lighting on", job.key)
            return
        if job.serial < self._queue.newest:
            log.info("%s: used by the newer lighting being built", job.key)
            return
        job.event = self._log.add(last.sequence, job.available, t, reason=job.key)
        prepared, lighting = self._last
        direct, ratio = self._direct
        times = {"lighting_ms": 0.0, "shade_ms": 0.0}
        radiance, shown, e_up = self._bounced(direct, prepared, ratio, t, times,
                                              lighting.fidelity)
        t["total_ms"] = (time.perf_counter() - t0) * 1e3
        self._publish(job, radiance, shown, t, job.key, last.env, prepared, lighting, times,
                      e_up, last.probe_env)
        log.info("%s: lighting %s bounced again (%.0f ms)", job.key,
                 version_list(job.event), t["total_ms"])

    def _publish(self, job, radiance, ratio, timings, reason, env, prepared, lighting,
                 times, table_irradiance=None, probe_env=None):
        self._version += 1
        r, ev = self.relighter, job.event
        state = LightingState(self._version, ev["sequence"], radiance, ratio, job.available,
                              dict(timings), reason, env, r.name, lighting.fidelity, r.budget,
                              table_irradiance, env if probe_env is None else probe_env)
        self._last = (prepared, lighting)
        with self._lock:
            self._latest = state
            self._log.published(ev, state, job.available, times)
        self.status = {"status": "ok", "message": f"lighting v{state.version} "
                                                  f"({state.fidelity}) from {ev['sequence']}"}
        if self.on_publish is not None:
            self.on_publish(state)
        return state


def budget_text(relighter, value):
    """How a relighter's budget is said in reasons and messages, by its method's declaration
    (the paper's: ``transfer coefficients per vertex: 32``)."""
    b = METHODS[relighter.name].budget
    return f"{b.help}: {'all' if value is None else value}"
