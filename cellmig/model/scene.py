"""The set-up of a scene: from a resolved config to the discrete problem and its initial state.

domain type → mesh; registered parts (reduction, material, traction, flow rule,
substrate); the fields the reduction needs, the scene's conditions and terms (cellmig.model.parts);
the Problem; and the initial solution. Collective: every rank builds the same scene.
"""
from __future__ import annotations

import numpy as np
from petsc4py import PETSc

from cellmig.config.settings import section
from cellmig.core.fields import FieldLayout
from cellmig.core.problem import Problem
from cellmig.domains import domain_of
from cellmig.model.parts import build_parts, check_substrate_finite, conditions, fields_for, free_boundary, terms_for


class Scene:
    """The discrete problem of one config: `domain`, `mesh`, `reference_box` (the undeformed
    extent), `parts`, `mechanics`, `layout`, `problem`."""

    def __init__(self, cfg: dict, comm):
        dom, model, disc = cfg["domain"], cfg["model"], section(cfg, "discretisation")
        self.cfg = cfg
        self.domain = domain_of(dom)
        self.mesh = self.domain.build_mesh(PETSc.Comm(comm))
        self.reference_box = self.mesh.bounding_box()   # the undeformed extent, for edge displacements
        self.parts = build_parts(model)
        check_substrate_finite(self.mesh, self.parts.substrate)
        dim = self.mesh.dim
        if self.parts.reduction.dim != dim:
            raise ValueError(f"reduction {model['reduction']['type']!r} is {self.parts.reduction.dim}D "
                             f"but the domain is {dim}D")
        self.mechanics = model["mechanics"]
        self.degree = disc.degree
        fields = fields_for(self.parts, self.degree, disc.pressure_degree)
        if not self.mechanics:
            fields = [f for f in fields if f.name == "p"]
        bcs = [bc for bc in conditions(self.mesh, dom, self.parts) if any(f.name == bc.field for f in fields)]
        self.layout = FieldLayout(self.mesh, fields, bcs)
        terms = terms_for(self.parts, self.mechanics, free_boundary(self.mesh, dom, self.parts.reduction))
        self.problem = Problem(self.layout, terms, disc.quadrature_degree)

    def initial_solution(self) -> PETSc.Vec:
        """u = 0, p = 0 inside (the edge values come from the conditions), and the
        reduction's constant initial values (Reduction.initial_values: for the solid the
        pressure that makes the rest state stress-free, Π0 = ∂Ψ/∂F(I)_zz, μ for
        neo-Hookean: a consistent initial value of the algebraic variable)."""
        X = self.problem.create_global()
        init = self.parts.reduction.initial_values(self.parts.material) if self.mechanics else {}
        init = {k: v for k, v in init.items() if k in self.layout.index}
        if init:
            U = np.zeros(self.layout.nlocal)
            for name, value in init.items():
                idx, _, _ = self.layout.field_slices_of_local(name)
                U[idx] = value
            self.problem.set_global(X, U)
        return X

    def resolution_warnings(self, tcfg: dict) -> list[str]:
        """Settings the mesh or the time scheme cannot honour, known before the first step."""
        out = []
        if self.mechanics:
            out += self.parts.reduction.discretisation_warnings({f.name: f.degree for f in self.layout.fields})
        kappa = getattr(self.parts.flow, "kappa", None)
        if kappa is None:
            return out
        h = self.mesh.max_cell_size()
        ell = np.sqrt(kappa * float(tcfg["dt"]))
        deg = self.degree
        if h / deg > ell:
            out.append(f"cell size {h:.3g} um (P{deg}) exceeds the polarisation boundary layer sqrt(kappa*dt) = "
                       f"{ell:.3g} um of the first step: early edge values are under-resolved")
        method = tcfg["method"]
        if method == "cn" or (method == "theta" and float(tcfg["theta"]) < 1.0):
            out.append("Crank-Nicolson / theta < 1 does not damp the jump of p at the leading edges at "
                       "t = 0: expect oscillations near the edges (backward Euler and BDF damp them)")
        return out
