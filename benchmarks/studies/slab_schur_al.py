"""Prototype: an augmented-Lagrangian Schur preconditioner for the slab (docs/solvers.md).

    python benchmarks/studies/slab_schur_al.py --dump CELLS BASE        e.g. --dump "[20,2,2]" /tmp/s20
    python benchmarks/studies/slab_schur_al.py BASE GAMMA [--split] [PETSc options]
    python benchmarks/studies/slab_schur_al.py --eig BASE           (small dumps: dense eigenvalues)
    python benchmarks/studies/slab_schur_al.py --slices BASE NSUB OVERLAP_UM     (Schwarz, no Schur split)

--dump runs configs/slab_strip.yaml at CELLS for one 10-min step (full Newton, direct) and
writes its last Jacobian (BASE.mat), the P1 mass matrix of Π (BASE.mp) and the global
indices of u, p, Π (BASE.npz). The solve mode solves J x = b (b random) with FGMRES (1e-9)
and a Schur fieldsplit {u, p} | Π (`lower`) whose *preconditioning* matrix has
γ Bᵀ W⁻¹ B added to its u–u block (B: the constraint rows against u, W: the lumped mass of
Π) and whose Schur complement is preconditioned by −M_Π/(1/μ + γ); the operator stays J.
The {u, p} block is factorised (MUMPS) unless PETSc options say otherwise
(-fieldsplit_up_pc_type ...); `--split` makes it a multiplicative u | p fieldsplit with GAMG
on each (u with the dumped rigid-body modes as near-nullspace), to be tuned by options
(-fieldsplit_up_fieldsplit_u_ksp_type cg -fieldsplit_up_fieldsplit_u_ksp_rtol 1e-2, ...).
Prints the Krylov iterations and times. Not wired into cellmig: what it measured is in
docs/solvers.md ("The slab's Schur preconditioner").
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MU = 2.5        # kPa, configs/slab_strip.yaml's neo-Hookean shear modulus


def dump(cells, base):
    sys.path.insert(0, ROOT)
    from mpi4py import MPI
    from petsc4py import PETSc

    from cellmig.config import load_config
    from cellmig.core import solvers
    from cellmig.model.simulation import Simulation
    cfg, _ = load_config(os.path.join(ROOT, "configs", "slab_strip.yaml"),
                         [f"domain.cells={cells}", "time.dt=10 min", "time.end=10 min", "output.fields=false",
                          "output.figures=false"])
    cfg.setdefault("solver", {})["petsc_options"] = {"snes_lag_jacobian": 1}
    sim = Simulation(cfg, None, MPI.COMM_WORLD)
    asm = sim.problem.assembler
    last = {}
    jacobian_values = asm.jacobian_values

    def keep_values(*a):
        last["vals"] = jacobian_values(*a)
        return last["vals"]
    asm.jacobian_values = keep_values
    sim.run()
    lay = sim.layout
    De = element_penalty(asm, last["vals"])
    for obj, ext in ((sim.problem.J, ".mat"), (solvers.pressure_mass(lay, "Pi", solvers.field_is(lay, ["Pi"]), 1.0), ".mp"),
                     (De, ".de")):
        v = PETSc.Viewer().createBinary(base + ext, "w")
        obj.view(v)
        v.destroy()
    is_u = solvers.field_is(lay, ["u"])
    modes = [v.getArray().copy() for v in solvers.rigid_body_modes_on(lay, is_u)]
    nodes = {n: lay.lgmap.apply(lay.field_slices_of_local(n)[0].ravel().astype(PETSc.IntType)).reshape(-1, 3) for n in ("u", "p")}
    xg = np.zeros((lay.nglobal, 3))          # the coordinates of every unknown (serial dump)
    for n in ("u", "p", "Pi"):
        idx, xyz, _ = lay.field_slices_of_local(n)
        g = lay.lgmap.apply(idx.ravel().astype(PETSc.IntType)).reshape(idx.shape)
        for k in range(idx.shape[1]):
            ok = g[:, k] >= 0
            xg[g[ok, k]] = xyz[ok]
    np.savez(base + ".npz", modes_u=np.array(modes), nodes_u=nodes["u"], nodes_p=nodes["p"], coords=xg,
             **{n: solvers.field_is(lay, [n]).getIndices() for n in ("u", "p", "Pi")})
    print(cells, lay.nglobal)


def element_penalty(asm, vals):
    """Σ_K B_Kᵀ W_K⁻¹ B_K on the Jacobian's own sparsity (core/augmented.py's element-wise
    augmentation, γ = 1), as a system-sized matrix with only its u–u block."""
    from cellmig.core.augmented import ElementAugmentation
    out = np.zeros_like(vals)
    asm.pair_views(out)[("u", "u")][...] = ElementAugmentation(asm, "Pi", "u").element_matrices(vals)
    M = asm.create_matrix()
    M.setValuesCOO(out)
    M.assemble()
    return M


def solve(base, gamma, split=False):
    from petsc4py import PETSc
    load = lambda ext: PETSc.Mat().load(PETSc.Viewer().createBinary(base + ext, "r"))  # noqa: E731
    J, Mp = load(".mat"), load(".mp")
    d = np.load(base + ".npz")
    iu, ipi = (PETSc.IS().createGeneral(d[k].astype(PETSc.IntType)) for k in ("u", "Pi"))
    iup = PETSc.IS().createGeneral(np.sort(np.concatenate([d["u"], d["p"]])).astype(PETSc.IntType))
    t0 = time.perf_counter()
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
    t_aug = time.perf_counter() - t0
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
    defaults = {"fieldsplit_up_ksp_type": "preonly", "fieldsplit_up_pc_type": "lu",
                "fieldsplit_up_pc_factor_mat_solver_type": "mumps", "fieldsplit_Pi_ksp_type": "preonly",
                "fieldsplit_Pi_pc_type": "lu"}
    if split:
        del defaults["fieldsplit_up_pc_factor_mat_solver_type"]
        defaults.update({"fieldsplit_up_pc_type": "fieldsplit", "fieldsplit_up_pc_fieldsplit_type": "multiplicative",
                         "fieldsplit_up_fieldsplit_u_ksp_type": "preonly", "fieldsplit_up_fieldsplit_u_pc_type": "gamg",
                         "fieldsplit_up_fieldsplit_p_ksp_type": "preonly", "fieldsplit_up_fieldsplit_p_pc_type": "gamg"})
    for k, v in defaults.items():
        if not o.hasName(k):
            o[k] = v
    if split:
        up = np.sort(np.concatenate([d["u"], d["p"]]))
        su, sp = (PETSc.IS().createGeneral(np.searchsorted(up, d[k]).astype(PETSc.IntType)) for k in ("u", "p"))
        sys.path.insert(0, ROOT)
        from cellmig.core.solvers import near_nullspace
        modes = [PETSc.Vec().createWithArray(m.copy()) for m in d["modes_u"]]
        su.compose("nearnullspace", near_nullspace(modes, PETSc.COMM_WORLD))
        pc.setFieldSplitType(PETSc.PC.CompositeType.ADDITIVE)     # as core/solvers.py.configure
        ipc = pc.getFieldSplitSubKSP()[0].getPC()
        pc.setFieldSplitType(PETSc.PC.CompositeType.SCHUR)
        ipc.setType("fieldsplit")
        ipc.setFieldSplitIS(("u", su), ("p", sp))
    ksp.setFromOptions()
    t0 = time.perf_counter()
    ksp.solve(b, x)
    t_solve = time.perf_counter() - t0
    r = b.duplicate()
    J.mult(x, r)
    r.axpy(-1.0, b)
    print(f"{base} gamma {gamma:g}: {ksp.getIterationNumber()} Krylov iterations, reason {ksp.getConvergedReason()}, "
          f"relative residual {r.norm() / b.norm():.1e}; augmenting {t_aug:.2f} s, set-up + solve {t_solve:.2f} s")


def eigenvalues(base, gammas=(0.0, 0.5, 1.0, 2.5, 10.0)):
    """The extreme eigenvalues of the symmetric part of A + γ Bᵀ W⁻¹ B (dense: small dumps only)."""
    import scipy.linalg
    import scipy.sparse
    from petsc4py import PETSc
    load = lambda ext: PETSc.Mat().load(PETSc.Viewer().createBinary(base + ext, "r"))  # noqa: E731
    J, Mp = load(".mat"), load(".mp")
    d = np.load(base + ".npz")
    iu, ipi = (PETSc.IS().createGeneral(d[k].astype(PETSc.IntType)) for k in ("u", "Pi"))

    def dense(M):
        i, j, v = M.getValuesCSR()
        return scipy.sparse.csr_matrix((v, j, i), shape=M.getSize()).toarray()
    A, B, W = dense(J.createSubMatrix(iu, iu)), dense(J.createSubMatrix(ipi, iu)), dense(Mp).sum(axis=1)
    G = B.T @ (B / W[:, None])
    for g in gammas:
        w = scipy.linalg.eigvalsh(0.5 * ((A + g * G) + (A + g * G).T))
        print(f"{base} gamma {g:g}: smallest {w[0]:.3g}, {w[1]:.3g}; largest {w[-1]:.4g}")


def slices(base, nsub, overlap):
    """GMRES + restricted additive Schwarz on the whole system, the subdomains `nsub` slices
    along x (each widened by `overlap` µm), each factorised by MUMPS: no Schur approximation."""
    from petsc4py import PETSc
    J = PETSc.Mat().load(PETSc.Viewer().createBinary(base + ".mat", "r"))
    x = np.load(base + ".npz")["coords"][:, 0]
    edges = np.linspace(x.min(), x.max(), nsub + 1)
    ext, own = [], []
    for k in range(nsub):
        lo, hi = edges[k], edges[k + 1]
        mine = (x >= lo) & ((x < hi) | (k == nsub - 1))
        near = (x >= lo - overlap) & (x <= hi + overlap)
        own.append(PETSc.IS().createGeneral(np.flatnonzero(mine).astype(PETSc.IntType)))
        ext.append(PETSc.IS().createGeneral(np.flatnonzero(near).astype(PETSc.IntType)))
    b = J.createVecLeft()
    b.setRandom()
    X = b.duplicate()
    ksp = PETSc.KSP().create()
    ksp.setOperators(J)
    ksp.setType("gmres")
    ksp.setGMRESRestart(300)
    ksp.setTolerances(rtol=1e-9, max_it=1000)
    pc = ksp.getPC()
    pc.setType("asm")
    pc.setASMLocalSubdomains(nsub, ext, own)
    pc.setASMType(PETSc.PC.ASMType.RESTRICT)
    o = PETSc.Options()
    o["sub_ksp_type"], o["sub_pc_type"], o["sub_pc_factor_mat_solver_type"] = "preonly", "lu", "mumps"
    ksp.setFromOptions()
    t0 = time.perf_counter()
    ksp.setUp()
    pc.setUpOnBlocks()
    t_factor = time.perf_counter() - t0
    t0 = time.perf_counter()
    ksp.solve(b, X)
    sizes = [i.getSize() for i in ext]
    print(f"{base} {nsub} slices, overlap {overlap:g} um ({min(sizes)}-{max(sizes)} unknowns each): "
          f"{ksp.getIterationNumber()} Krylov iterations, reason {ksp.getConvergedReason()}; factorisations "
          f"{t_factor:.2f} s, iterations {time.perf_counter() - t0:.2f} s")


if __name__ == "__main__":
    if sys.argv[1:2] == ["--dump"]:
        dump(sys.argv[2], sys.argv[3])
    elif sys.argv[1:2] == ["--slices"]:
        slices(sys.argv[2], int(sys.argv[3]), float(sys.argv[4]))
    elif sys.argv[1:2] == ["--eig"]:
        eigenvalues(sys.argv[2])
    else:
        import petsc4py
        split = "--split" in sys.argv
        args = [a for a in sys.argv if a != "--split"]
        petsc4py.init([args[0]] + args[3:])
        solve(args[1], float(args[2]), split)
