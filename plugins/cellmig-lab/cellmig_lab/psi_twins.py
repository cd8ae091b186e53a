"""cellmig's neo-Hookean and this package's Maxwell law again, written as energies only.

They exist to show that the energy route (cellmig.materials.energy) gives the hand-written
laws' P and tangent (to round-off, tests/test_energy.py) and to time it against them
(benchmarks/studies/energy_materials.py). They register only when this module is imported
(`plugins: [cellmig_lab.psi_twins]` in a config, `cellmig check --plugin cellmig_lab.psi_twins
maxwell_psi`), so that `cellmig plugins` does not list every law twice.

Maxwell branch: Ψ(C; A) = μ/2 (tr C − 3) + μ_v/2 (C : A⁻¹ − 3) with the viscous metric A
updated by backward Euler, A_{n+1} = (A_n + a C)/(1 + a), a = Δt/τ — the energy and the
update of cellmig_lab/maxwell.py, without its stress and its 4th-order tangent.
"""
from __future__ import annotations

import numpy as np

from cellmig.materials.energy import EnergyLaw, tm
from cellmig.materials.neohookean import NeoHookean
from cellmig.registries import MATERIALS

from .maxwell import MaxwellNeoHookean

_I = np.eye(3)
SOURCE = "cellmig_lab.psi_twins"


@MATERIALS.register("neo_hookean_psi", source=SOURCE)
class NeoHookeanPsi(EnergyLaw):
    """Incompressible neo-Hookean solid written as Ψ = μ/2 (tr C − 3)."""

    plugin_api = 1
    params = NeoHookean.params

    def psi(self, C, iv):
        return self.mu / 2 * (tm.trace(C) - 3)


@MATERIALS.register("maxwell_psi", source=SOURCE)
class MaxwellPsi(EnergyLaw):
    """Neo-Hookean spring ∥ Maxwell branch written as Ψ(C; A) and the update of A."""

    plugin_api = 1
    params = MaxwellNeoHookean.params
    internal_variables = {"visc_A": (3, 3)}     # A − I, as in the hand-written law

    def evolve(self, C, iv, dt):
        a = dt / self.tau
        return {"visc_A": (_I + iv["visc_A"] + a * C) / (1 + a) - _I}

    def psi(self, C, iv):
        B = tm.linalg.inv(_I + iv["visc_A"])
        return self.mu / 2 * (tm.trace(C) - 3) + self.mu_v / 2 * (tm.trace(C @ B) - 3)
