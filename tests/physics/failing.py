"""A test helper: a torque source that fails part-way (a diverging run, for the live caches'
error paths)."""
import math


class FailsAt:
    """Wraps a torque source (a controller, a key replay): its torque turns NaN from ``t_fail``
    on; every other attribute (``state``, ``on_event``, ...) is the wrapped source's."""

    def __init__(self, src, t_fail):
        self.src, self.t_fail = src, t_fail

    def __call__(self, t_s, sim):
        u = self.src(t_s, sim)
        return (math.nan, math.nan) if t_s >= self.t_fail else u

    def __getattr__(self, name):
        return getattr(self.src, name)
