"""The lighting worker's record: one event per light or budget job, its published versions,
and when each was first shown (see :mod:`ar_relight.pipeline.lighting` for the fields)."""

import time

# Versions whose first frame :meth:`EventLog.shown` still records (older ones are shown long
# ago or never).
SHOWN_VERSIONS = 64


def version_list(event):
    """An event's published versions as the log says them ("v1 coarse, v2 full")."""
    return ", ".join(f"v{e['version']} {e['fidelity']}" for e in event["versions"]) or "none"


class EventLog:
    """The events of a worker whose relighter is ``relighter`` (its name and fidelities);
    ``lock`` is the worker's lock of its latest state, held here while the shown fields are
    read or written, so a version is recorded by the time any reader can see it."""

    def __init__(self, relighter, lock):
        self.relighter, self._lock = relighter, lock
        self.events = []
        self._shown = {}  # version -> (its event, its entry in the event's versions)

    def add(self, label, available, timings, **more):
        """A new job's event with nothing published or shown yet, appended."""
        ev = {"sequence": label, "available_wall": available, "timings_ms": timings,
              "method": self.relighter.name, "version": None, "full_version": None,
              "versions": [], "latency_ms": None, "first_frame": None,
              "full_latency_ms": None, "full_first_frame": None, **more}
        self.events.append(ev)
        return ev

    def published(self, ev, state, available, times):
        """``state`` (a LightingState) of event ``ev`` was published, its input available at
        ``available`` (perf_counter), with its stage ``times``; call with the lock held."""
        entry = {"version": state.version, "fidelity": state.fidelity,
                 "budget": state.budget,
                 "ready_ms": (time.perf_counter() - available) * 1e3, **times,
                 "first_frame": None, "latency_ms": None}
        ev["versions"].append(entry)
        self._shown[state.version] = (ev, entry)
        self._shown.pop(state.version - SHOWN_VERSIONS, None)  # a session runs for days
        ev["version"] = ev["version"] or state.version
        if state.fidelity == self.relighter.fidelities[-1]:
            ev["full_version"] = state.version

    def shown(self, version, frame, t_shown):
        """Version ``version`` was first shown in ``frame`` at ``t_shown`` (perf_counter): its
        entry's and its event's latencies (first shown, full accuracy) are filled once.
        Returns its latency (ms from its input's availability), None if already known or
        the version is not (or no longer) recorded."""
        with self._lock:
            found = self._shown.get(version)
            if found is None:
                return None
            ev, entry = found
            if entry["first_frame"] is not None:
                return None
            ms = (t_shown - ev["available_wall"]) * 1e3
            entry["first_frame"], entry["latency_ms"] = frame, ms
            if ev["first_frame"] is None:
                ev["first_frame"], ev["latency_ms"] = frame, ms
            if entry["fidelity"] == self.relighter.fidelities[-1] and \
                    ev["full_first_frame"] is None:
                ev["full_first_frame"], ev["full_latency_ms"] = frame, ms
            return ms
