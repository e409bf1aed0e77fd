"""The live viewer's controls: one table, which the page builds its widgets from and which
runs them (:mod:`ar_relight.sinks.controls`), and what each control does.

The budget control is the relighting method's declared budget (its ``Param``: name, label,
check; the choices its relighter can take, ``Method.budget_choices``), so each method's page
shows its own and nothing here lists a method's settings.
"""

import functools
import time

from ar_relight.pipeline.lighting import budget_text
from ar_relight.pipeline.rig import ManualRig
from ar_relight.sinks.controls import Control, check_bool, run_control


def event(level, text):
    """An event line for the page, stamped with the time it is made."""
    return {"time": time.strftime("%H:%M:%S"), "level": level, "text": text}


class LiveControls:
    """The controls of a live session, run on the web server's executor threads.

    Parameters
    ----------
    obj : the session's VirtualObject (its relighter, its method, whether it has a shadow).
    worker : the LightingWorker (``set_budget``).
    probe : the probe thread (``recapture``; ``confirm_view`` when a ManualRig turns it).
    events : a deque of the page's event lines (time, level, text), appended by :meth:`note`.

    :attr:`table` is the table, in the page's order; :attr:`shadows` whether the video loop
    draws the shadow.
    """

    def __init__(self, obj, worker, probe, events):
        self.object, self.method, self.worker, self.probe = obj, obj.method, worker, probe
        self.events = events
        self.shadows = obj.plane is not None
        self.table = self._table()

    def _table(self):
        """The viewer's controls, in the page's order: the only place they are listed."""
        m, r = self.method, self.object.relighter
        b = m.budget
        return (
            Control("recapture", "button", "Recapture lighting now", apply=self._recapture),
            Control("shadows", "switch", "Shadows", apply=self._set_shadows,
                    check=functools.partial(check_bool, what="shadows"),
                    current=lambda: self.shadows, enabled=self.object.plane is not None,
                    note="this object has no support plane: no shadow"),
            Control(b.name, "select", b.help[:1].upper() + b.help[1:],
                    apply=self._set_budget, choices=m.budget_choices(r),
                    check=functools.partial(m.check_budget, r), current=lambda: r.budget),
            Control("show_envmap", "page", "Show environment map"),
        ) + ((Control("confirm_view", "button", "Probe turned: take this view",
                      apply=self.probe.confirm_view),)
             if isinstance(getattr(self.probe, "rig", None), ManualRig) else ())

    def run(self, name, value):
        """Run one of the viewer's controls; returns a dict for the page, raises a
        ParameterError for an unknown name or a bad value."""
        return run_control(self.table, name, value)

    def note(self, level, text):
        """An event line for the page."""
        self.events.append(event(level, text))

    def _recapture(self, _value):
        out = self.probe.recapture()
        self.note("info", out["message"])
        return out

    def _set_shadows(self, on):
        self.shadows = on
        self.note("info", f"shadows {'on' if on else 'off'}")
        return {"shadows": on}

    def _set_budget(self, value):
        self.worker.set_budget(value)
        text = budget_text(self.object.relighter, value)
        self.note("info", text)
        return {self.method.budget.name: value, "message": text}
