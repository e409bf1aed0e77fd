"""``bench probe-live``: a light switched in the room → the composite, through a live probe
camera.

A live session (the bundled recording as the AR camera, looped) with a probe camera
(``--probe camera:N``) that is the stand-in world's simulated UVC device
(``world.device.SimulatedCamera``: V4L2 units, 2–4 frames of exposure latency, 20 % mains
flicker, shot and read noise, 30 fps) behind an upward fisheye, looking at a grey room with
one lamp 7500x the walls. Once the session runs, the lamp is moved to the other side of the
room every few seconds (``switch``); for each switch: the time until a composited frame is
lit by a map that has the lamp on the new side, and the probe's bracket and map-cycle
times. Also the AR frames dropped over the session, with the probe watching and bracketing.
The target: a switch reaches the composite within 2 s, no manual recapture.
"""

import threading
import time
from pathlib import Path

import numpy as np

from ar_relight.bench.timing import machine, summary, write_report
from ar_relight.capture.geometry import GEOMETRIES
from ar_relight.core.equirect import pixel_directions

RECORDING = Path(__file__).resolve().parents[2] / "recordings" / "tabletop_default"
FRAME = (240, 320)
MAP_HEIGHT = 64
SWITCH_EVERY_S = 4.0


def lamp_room(azimuth_deg, h=MAP_HEIGHT, lamp=3000.0):
    """A grey room (radiance 0.4) with one lamp 4 deg in radius, 45 deg up, at ``azimuth_deg``:
    7500x the walls, as a bulb is (more stops than 8-bit frames: the bracket must extend)."""
    d = pixel_directions(h)
    env = np.full((h, 2 * h, 3), 0.4, np.float32)
    a, el = np.radians(azimuth_deg), np.radians(45.0)
    to = np.array([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)])
    env[(d @ to) > np.cos(np.radians(4.0))] = lamp
    return env


def lamp_side(env):
    """Which half of the sky holds the light, "+X" or "-X": the lamp carries > 90 % of the
    sky's power in either room, so a map says it unambiguously."""
    d = pixel_directions(env.shape[0])
    up = d[..., 2] > 0
    return "+X" if env[up & (d[..., 0] > 0)].sum() > env[up & (d[..., 0] < 0)].sum() else "-X"


def _wait(pred, timeout, stop):
    deadline = time.perf_counter() + timeout
    while time.perf_counter() < deadline and not stop.is_set():
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def _session(switches, mesh, method):
    from ar_relight.pipeline.live import Live, LiveOptions
    from ar_relight.pipeline.probe_device import DeviceProbeOptions
    from ar_relight.world.device import SimulatedCamera

    rooms = {"+X": lamp_room(0.0), "-X": lamp_room(180.0)}
    cam = SimulatedCamera(rooms["+X"], GEOMETRIES["fisheye-up"].rays(FRAME), fps=30, seed=5,
                          noise=True, flicker=0.2)
    live = Live(str(RECORDING), "camera:0", mesh, None,
                LiveOptions(env_height=MAP_HEIGHT, keep_history=True, loop=True,
                            method=method, device_probe=DeviceProbeOptions(refresh_s=60.0)),
                open_device=lambda index: cam)
    sides = {}
    live.worker.on_publish = lambda light: sides.__setitem__(light.version, lamp_side(light.env))
    out = {"latency_s": [], "missed": 0}

    def user():
        try:
            if not _wait(lambda: len(live.frame_rows) >= 20, 60, live.stop_event):
                return
            side = "+X"
            for _ in range(switches):
                side = "-X" if side == "+X" else "+X"
                t = time.perf_counter()
                seen = len(live.frame_rows)
                cam.switch(rooms[side])

                def shown(side=side, seen=seen):
                    return [r for r in list(live.frame_rows)[seen:]
                            if sides.get(r["lighting_version"]) == side]

                if _wait(lambda: bool(shown()), SWITCH_EVERY_S + 4, live.stop_event):
                    r = shown()[0]
                    out["latency_s"].append(live.clock.wall(r["timestamp_s"])
                                            + r["latency_ms"] / 1e3 - t)
                else:
                    out["missed"] += 1
                _wait(lambda: False, max(0.0, t + SWITCH_EVERY_S - time.perf_counter()),
                      live.stop_event)
        finally:
            live.stop_event.set()

    thread = threading.Thread(target=user)
    thread.start()
    live.run(duration_s=60 + switches * (SWITCH_EVERY_S + 4))
    thread.join()
    return out, live.probe.device_state(), live


def run(out_dir, repeats=5, quick=False):
    switches = 2 if quick else max(2, repeats)
    mesh, method = ("sphere_cluster", "sh") if quick else ("torus_knot", "paper")
    out, st, live = _session(switches, mesh, method)
    lat = out["latency_s"]
    s = summary(lat) if lat else {"median_s": None, "p95_s": None, "runs": 0}
    b = st.get("last_bracket") or {}
    frames, dropped = live.frames_done, live.slot.dropped
    row = {"mesh": mesh, "method": method, "switches": switches, "shown": len(lat),
           "missed": out["missed"],
           "latency_median_s": s["median_s"], "latency_p95_s": s["p95_s"],
           "latency_max_s": max(lat) if lat else None,
           "bracket_s": b.get("elapsed_s"), "exposures": len(b.get("times_s", [])),
           "cycle_s": st.get("cycle_s"), "maps": st.get("maps"),
           "merge_map_ms": 1e3 * float(np.median(live.probe.work_s))
           if live.probe.work_s else None,
           "frames": frames, "dropped": dropped}
    columns = [("mesh", "mesh", "{}"), ("method", "method", "{}"),
               ("switches shown", "shown", "{}"), ("missed", "missed", "{}"),
               ("switch → composite median s", "latency_median_s", "{:.2f}"),
               ("p95 s", "latency_p95_s", "{:.2f}"), ("max s", "latency_max_s", "{:.2f}"),
               ("bracket s", "bracket_s", "{:.2f}"), ("exposures", "exposures", "{}"),
               ("map cycle s", "cycle_s", "{:.2f}"), ("merge + map ms", "merge_map_ms",
                                                       "{:.0f}"),
               ("maps", "maps", "{}"), ("AR frames", "frames", "{}"),
               ("AR frames dropped", "dropped", "{}")]
    notes = [f"Simulated V4L2 probe {FRAME[1]}x{FRAME[0]} at 30 fps behind an upward fisheye, "
             f"20 % flicker, noise; the lamp moved every {SWITCH_EVERY_S:g} s; map "
             f"{2 * MAP_HEIGHT}x{MAP_HEIGHT}; target: within 2 s."]
    meta = {"machine": machine(), "frame": list(FRAME), "map_height": MAP_HEIGHT,
            "latencies_s": lat}
    return write_report(Path(out_dir), "probe-live", [row], columns, meta, notes)
