"""Prototype: an augmented-Lagrangian Schur preconditioner for the slab (docs/solvers.md).

    python benchmarks/slab_schur_al.py --dump CELLS BASE        e.g. --dump "[20,2,2]" /tmp/s20
    python benchmarks/slab_schur_al.py BASE GAMMA [PETSc options]

--dump runs configs/slab_strip.yaml at CELLS for one 10-min step (full Newton, direct) and
writes its last Jacobian (BASE.mat), the P1 mass matrix of Π (BASE.mp) and the global
indices of u, p, Π (BASE.npz). The solve mode solves J x = b (b random) with FGMRES (1e-9)
and a Schur fieldsplit {u, p} | Π (`lower`) whose *preconditioning* matrix has
γ Bᵀ W⁻¹ B added to its u–u block (B: the constraint rows against u, W: the lumped mass of
Π) and whose Schur complement is preconditioned by −M_Π/(1/μ + γ); the operator stays J.
The {u, p} block is factorised (MUMPS) unless PETSc options say otherwise
(-fieldsplit_up_pc_type ...). Prints the Krylov iterations. Not wired into cellmig.
"""
from __future__ import annotations

import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MU = 2.5        # kPa, configs/slab_strip.yaml's neo-Hookean shear modulus


def dump(cells, base):
    sys.path.insert(0, ROOT)
    from mpi4py import MPI
    from petsc4py import PETSc

    from cellmig.config import load_config
    from cellmig.core import solvers
    from cellmig.simulation import Simulation
    cfg, _ = load_config(os.path.join(ROOT, "configs", "slab_strip.yaml"),
                         [f"domain.cells={cells}", "time.dt=10 min", "time.end=10 min", "output.fields=false",
                          "output.figures=false"])
    cfg.setdefault("solver", {})["petsc_options"] = {"snes_lag_jacobian": 1}
    sim = Simulation(cfg, None, MPI.COMM_WORLD)
    sim.run()
    lay = sim.layout
    for obj, ext in ((sim.problem.J, ".mat"), (solvers.pressure_mass(lay, "Pi", solvers._field_is(lay, ["Pi"]), 1.0), ".mp")):
        v = PETSc.Viewer().createBinary(base + ext, "w")
        obj.view(v)
        v.destroy()
    np.savez(base + ".npz", **{n: solvers._field_is(lay, [n]).getIndices() for n in ("u", "p", "Pi")})
    print(cells, lay.nglobal)


def solve(base, gamma):
    from petsc4py import PETSc
    load = lambda ext: PETSc.Mat().load(PETSc.Viewer().createBinary(base + ext, "r"))  # noqa: E731
    J, Mp = load(".mat"), load(".mp")
    d = np.load(base + ".npz")
    iu, ipi = (PETSc.IS().createGeneral(d[k].astype(PETSc.IntType)) for k in ("u", "Pi"))
    iup = PETSc.IS().createGeneral(np.sort(np.concatenate([d["u"], d["p"]])).astype(PETSc.IntType))
    P = J.copy()
    if gamma > 0:
        B = J.createSubMatrix(ipi, iu)
        w = Mp.createVecLeft()
        ones = Mp.createVecRight()
        ones.set(1.0)
        Mp.mult(ones, w)                  # lumped mass
        w.reciprocal()
        WB = B.copy()
        WB.diagonalScale(L=w)
        G = B.transposeMatMult(WB)        # Bᵀ W⁻¹ B on u's own numbering
        Gi, Gj, Gv = G.getValuesCSR()
        rows = np.repeat(d["u"], np.diff(Gi)).astype(PETSc.IntType)
        cols = d["u"][Gj].astype(PETSc.IntType)
        A = PETSc.Mat().createAIJ(J.getSize())
        A.setPreallocationCOO(rows, cols)
        A.setValuesCOO(gamma * Gv)
        A.assemble()
        P.axpy(1.0, A, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
    b = J.createVecLeft()
    b.setRandom()
    x = b.duplicate()
    ksp = PETSc.KSP().create()
    ksp.setOperators(J, P)
    ksp.setType("fgmres")
    ksp.setTolerances(rtol=1e-9, max_it=1000)
    ksp.setGMRESRestart(200)
    pc = ksp.getPC()
    pc.setType("fieldsplit")
    pc.setFieldSplitType(PETSc.PC.CompositeType.SCHUR)
    pc.setFieldSplitIS(("up", iup), ("Pi", ipi))
    pc.setFieldSplitSchurFactType(PETSc.PC.FieldSplitSchurFactType.LOWER)
    S = Mp.copy()
    S.scale(-1.0 / (1.0 / MU + gamma))
    pc.setFieldSplitSchurPreType(PETSc.PC.FieldSplitSchurPreType.USER, S)
    o = PETSc.Options()
    for k, v in {"fieldsplit_up_ksp_type": "preonly", "fieldsplit_up_pc_type": "lu",
                 "fieldsplit_up_pc_factor_mat_solver_type": "mumps", "fieldsplit_Pi_ksp_type": "preonly",
                 "fieldsplit_Pi_pc_type": "lu"}.items():
        if not o.hasName(k):
            o[k] = v
    ksp.setFromOptions()
    ksp.solve(b, x)
    r = b.duplicate()
    J.mult(x, r)
    r.axpy(-1.0, b)
    print(f"{base} gamma {gamma:g}: {ksp.getIterationNumber()} Krylov iterations, reason {ksp.getConvergedReason()}, "
          f"relative residual {r.norm() / b.norm():.1e}")


if __name__ == "__main__":
    if sys.argv[1:2] == ["--dump"]:
        dump(sys.argv[2], sys.argv[3])
    else:
        import petsc4py
        petsc4py.init([sys.argv[0]] + sys.argv[3:])
        solve(sys.argv[1], float(sys.argv[2]))
