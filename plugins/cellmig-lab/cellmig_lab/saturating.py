"""A saturating propulsion law, f̃ = f_max E_s / (E_s + E_half): durotaxis weakens where the
mean stiffness is high, as the paper says future versions should allow."""
from __future__ import annotations

import numpy as np

from cellmig.core.registry import Param
from cellmig.physics.traction_laws import FRICTION, TractionLaw


class Saturating(TractionLaw):
    """f̃ = f_max E_s/(E_s + E_half): saturates on stiff substrates."""

    plugin_api = 1
    params = (
        FRICTION,
        Param("f_max", "kPa", 0.4, minimum=0.0, doc="propulsion stress on an infinitely stiff substrate"),
        Param("E_half", "kPa", 10.0, minimum=0.0, exclusive_minimum=True, doc="stiffness at half the maximum"),
    )
    depends_on_stiffness = True

    def value(self, E):
        E = np.asarray(E, float)
        return self.f_max * E / (E + self.E_half)

    def derivative(self, E):
        E = np.asarray(E, float)
        return self.f_max * self.E_half / (E + self.E_half) ** 2
