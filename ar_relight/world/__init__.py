"""The stand-in world: a procedural HDR room, simulated probe and AR cameras, and recorded
sessions rendered by an independent renderer (Mitsuba 3) with ground truth kept apart.

Nothing in the pipeline imports this package; it only makes data for it.
"""

from ar_relight.world.config import WorldConfig
from ar_relight.world.room import LightingState, default_states, render_room
from ar_relight.world.sensor import ResponseCurve, Sensor

__all__ = ["LightingState", "ResponseCurve", "Sensor", "WorldConfig", "default_states",
           "render_room"]
