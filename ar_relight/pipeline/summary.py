"""A session's changes of light as lines of text, from the events the lighting worker records
(:attr:`.lighting.LightingWorker.events`, whose keys that module describes): replay's
``ReplayResult.lighting`` and the live summary's ``lighting``."""

from ar_relight.pipeline.lighting import is_rebounce


def lighting_line(ev, shown="shown"):
    """One change of light: the first of its versions shown (a later one may be the first:
    frames take the newest) and when its full version was. ``shown``: the verb for a frame
    reaching its output ("sent" for live's viewer)."""
    def at(frame, ms):
        return f"frame {frame}, {ms:.0f} ms"

    seen = [e for e in ev["versions"] if e["first_frame"] is not None]
    if not seen:
        return f"{ev['sequence']}: lighting v{ev['version']} never {shown}"
    first = seen[0]
    text = (f"{ev['sequence']}: lighting v{first['version']} ({first['fidelity']}) first "
            f"{shown} at {at(first['first_frame'], first['latency_ms'])}")
    if first["version"] != ev.get("full_version"):
        if ev.get("full_first_frame") is not None:
            text += f"; full v{ev['full_version']} at " \
                    f"{at(ev['full_first_frame'], ev['full_latency_ms'])}"
        elif ev.get("full_version"):
            text += f"; full v{ev['full_version']} never {shown}"
        else:
            text += "; no full version (superseded)"
    return text + " after the input was available"


def replay_lighting_lines(events):
    """Replay's lighting events, one line each: a sequence skipped or superseded before it
    made a version, a bounce applied again for the table's albedo, or a change of light with
    its stage timings. Events that made nothing to report give no line."""
    lines = []
    for e in events:
        if e.get("skipped") or (e.get("superseded") and not e.get("version")):
            lines.append(f"{e['sequence']}: {e.get('skipped') or 'superseded ' + e['superseded']}")
        elif e.get("version") and is_rebounce(e):
            lines.append(f"{lighting_line(e)} ({e['reason']} found in the frames: the bounce "
                         f"applied again)")
        elif e.get("version"):
            t = e["timings_ms"]
            lines.append(f"{lighting_line(e)} (capture {t.get('capture_ms', 0):.0f} ms, "
                         f"lighting {t.get('lighting_ms', 0):.0f} ms, shading "
                         f"{t.get('shade_ms', 0):.0f} ms)")
    return lines


def live_lighting_lines(events):
    """Live's changes of light that made a version, one line each (frames "sent")."""
    return [lighting_line(e, "sent") for e in events if e.get("version")]
