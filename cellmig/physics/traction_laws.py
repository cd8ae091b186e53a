"""Traction laws: friction ζ and the propulsion stress f̃(E_s) of T = −ζ u̇ + f̃(E_s) p."""
from __future__ import annotations

import numpy as np

from cellmig.core.registry import Param
from cellmig.registries import TRACTIONS


class TractionLaw:
    params = ()

    def __init__(self, **kw):
        for p in self.params:
            setattr(self, p.name, float(kw.get(p.name, p.default)))

    depends_on_stiffness = False

    def value(self, E: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def derivative(self, E: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError


FRICTION = Param("zeta", "kPa*s/um", 1.0, minimum=0.0, exclusive_minimum=True,
                 doc="friction coefficient ζ (1 nN μm⁻³ s = 1 kPa s/μm)")


@TRACTIONS.register("linear_stiffness")
class LinearStiffness(TractionLaw):
    """The paper's f̃ = f_ref + ξ E_s/E_s,ref (ξ = 0: stiffness-independent propulsion)."""

    params = (
        FRICTION,
        Param("f_ref", "kPa", 0.25, minimum=0.0, doc="propulsion (traction) stress without stiffness weighting"),
        Param("xi", "kPa", 0.0, minimum=0.0, example=0.008, doc="stiffness weighting ξ (hypothesis ii: 8 Pa)"),
        Param("E_ref", "kPa", 8.0, minimum=0.0, exclusive_minimum=True, doc="reference substrate modulus E_s,ref"),
    )

    @property
    def depends_on_stiffness(self):
        return self.xi != 0.0

    def value(self, E):
        return self.f_ref + self.xi * np.asarray(E) / self.E_ref

    def derivative(self, E):
        return np.full(np.shape(E), self.xi / self.E_ref)
