"""The lighting worker's shading steps, each timed: a map prepared for the relighter, the shadow
ratios from it, a fidelity's lighting and shading, and the bounce after any shading."""

import time

from ar_relight.relight.bounce import COARSE_BOUNCES


class Shading:
    """The steps of ``relighter`` (a relighter of :mod:`ar_relight.relight.methods`),
    ``shadow`` (relight.shadow.ShadowRatio or None) and ``interreflection``
    (relight.bounce.Interreflection or None). Each step adds its milliseconds to the job's
    timings ``t`` it is given."""

    def __init__(self, relighter, shadow, interreflection):
        self.relighter, self.shadow, self.interreflection = relighter, shadow, interreflection

    def prepare(self, env, t):
        """The relighter's prepared map of ``env`` (H, 2H, 3) float32 (``prepare_ms``)."""
        a = time.perf_counter()
        prepared = self.relighter.prepare(env)
        t["prepare_ms"] = (time.perf_counter() - a) * 1e3
        return prepared

    def ratio(self, prepared, t):
        """The shadow ratios (M,) float32 of a prepared map, None without a plane
        (``shadow_ms``)."""
        a = time.perf_counter()
        ratio = self.shadow.ratio(prepared) if self.shadow is not None else None
        t["shadow_ms"] = (time.perf_counter() - a) * 1e3
        return ratio

    def fidelity(self, prepared, fid, t, check):
        """(lighting, direct radiance (V, 3) float32, its times) of fidelity ``fid``;
        ``check(stage)`` is called before each of the two steps (it raises to stop)."""
        r = self.relighter
        check(f"the {fid} lighting")
        a = time.perf_counter()
        lighting = r.lighting(prepared, fidelity=fid)
        b = time.perf_counter()
        check(f"the {fid} shading")
        radiance = r.shade(lighting)
        c = time.perf_counter()
        times = {"lighting_ms": (b - a) * 1e3, "shade_ms": (c - b) * 1e3}
        t[f"{fid}_lighting_ms"], t[f"{fid}_shade_ms"] = times.values()
        t["lighting_ms"] += times["lighting_ms"]
        t["shade_ms"] += times["shade_ms"]
        return lighting, radiance, times

    def bounce(self, direct, prepared, ratio, t, times, fid):
        """(radiance, shadow ratio, table irradiance) to publish for a shading's ``direct``
        radiance and the rebuild's direct ``ratio``: the interreflection's, timed into ``t``
        and ``times`` (``bounce_ms``; fewer bounces for a coarse fidelity); without one, the
        inputs themselves and None."""
        ir = self.interreflection
        if ir is None:
            return direct, ratio, None
        a = time.perf_counter()
        coarse = fid is not None and fid != self.relighter.fidelities[-1]
        radiance, shown = ir.apply(direct, prepared, ratio,
                                   bounces=COARSE_BOUNCES if coarse else None)
        e_up = ir.table_irradiance(prepared)
        times["bounce_ms"] = ms = (time.perf_counter() - a) * 1e3
        t[f"{fid}_bounce_ms"] = ms
        t["bounce_ms"] = t.get("bounce_ms", 0.0) + ms
        return radiance, shown, e_up
