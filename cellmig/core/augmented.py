"""The iterative solver of a saddle point: an augmented-Lagrangian block preconditioner.

A field without a diagonal block (a Lagrange multiplier m, the solid's Π, P1) constrains a
primal vector field u (the displacement) through the rows B = ∂R_m/∂u; the other fields (r:
the polarisation) are a block of their own. The Jacobian J is the operator of an outer FGMRES;
its preconditioner is the block lower-triangular

    [ A_γ         ]        A_γ = A_uu + γ Bᵀ W⁻¹ B   (W: the lumped mass of m, a diagonal)
    [ A_ru   A_rr ]        Ŝ   = −W / (SCHUR γ)       (the augmented Schur complement)
    [ B      0   Ŝ ]

applied as: u by CG on A_γ (applied matrix-free: A_uu x + γ Bᵀ(W⁻¹(B x))) preconditioned
by GAMG on A_s = A_uu + γ Σ_K B_Kᵀ W_K⁻¹ B_K, the element-wise form of the augmentation (on
the Jacobian's own sparsity; the preconditioning matrix P that TS hands the solver is J with
that u–u block, `ElementAugmentation`); then r by GMRES + GAMG on A_rr with the right-hand
side less A_ru y_u; then m from the Schur complement. Why each piece (the thin slab's numbers: docs/solvers.md, "The
slab's Schur preconditioner" and "The augmented-Lagrangian preconditioner"):

- without augmentation the pressure mass matrix models the thin slab's Schur complement
  worse and worse as the mesh resolves the thickness (the iterations grow with the mesh, even
  with an exact {u, p} block); with it they stay the same at every size;
- A_uu alone is indefinite (the −Π part of the stress); A_γ is positive from γ ≈ 0.4 of the
  scale below, so CG and GAMG apply;
- GAMG on the assembled A_γ (its Bᵀ W⁻¹ B couples neighbouring elements' nodes) costs several times
  the set-up of GAMG on A_s, and converges no faster;
- the polarisation block is strongly anisotropic on a thin slab (diffusion across the
  thickness, the mass along it): one GAMG V-cycle is far from its inverse (many times the
  outer iterations of the inner GMRES); GAMG's threshold 0.05 cuts its iterations.

γ is scale-free: GAMMA_FACTOR × |the sum of A_uu's element diagonals| over the sum of the
element-wise augmentation's, set at the first Jacobian (reduced over the ranks) and kept. The
inner solves are PETSc objects under the outer solver's prefix + "al_u_" and "al_r_": their
defaults are core/solvers.py's options (CG 0.3 and GMRES 0.1, GAMG), and every option reaches
them (e.g. -al_u_ksp_rtol 1e-3). A_uu is not quite symmetric (friction and propulsion
tangents), so CG on A_γ is an approximation the outer FGMRES absorbs (CG still converges
in a few iterations per application: docs/solvers.md, "Numbers behind the code").
"""
from __future__ import annotations

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc

# γ against A_uu's scale (on the slab γ comes out about μ at every mesh: docs/solvers.md)
GAMMA_FACTOR = 0.2
# the Schur complement's scale: −W/(SCHUR γ), the value with the fewest outer iterations on
# the slab (docs/solvers.md, "Numbers behind the code")
SCHUR = 4.0
# the inner solves' relative tolerances: loose, the outer FGMRES makes up for them, and the
# linear solve is fastest so (docs/solvers.md: "The augmented-Lagrangian preconditioner" and
# "Numbers behind the code"). They are core/solvers.py's option defaults (al_u_ksp_rtol,
# al_r_ksp_rtol); these are the fall-backs of a PC made otherwise.
U_RTOL = 0.3
R_RTOL = 0.1


class ElementAugmentation:
    """The preconditioning matrix's values: the Jacobian's with γ Σ_K B_Kᵀ W_K⁻¹ B_K added to
    its u–u element matrices (B_K: the element's m rows against u; W_K = ∫_K φ_i of m's basis)."""

    def __init__(self, assembler, multiplier: str, primal: str, comm=None):
        if assembler.line is not None:
            raise NotImplementedError("the augmented-Lagrangian preconditioner is for 2D/3D meshes")
        self.assembler = assembler
        self.multiplier, self.primal = multiplier, primal
        self.comm = comm
        rule = assembler.main
        self.W = rule.wdet @ rule.phi[multiplier]            # (nc, nb)
        ok = bool(len(self.W) == 0 or (self.W > 0).all())
        if comm is not None and comm.Get_size() > 1:
            ok = bool(comm.allreduce(ok, op=MPI.LAND))       # every rank raises, or none
        if not ok:
            raise ValueError("the augmented-Lagrangian preconditioner needs a P1 multiplier")
        self.gamma = None

    def element_matrices(self, vals: np.ndarray) -> np.ndarray:
        """Σ_i B_K,iᵀ B_K,i / W_K,i of every element, (nc, nu, k, nu, k), from the Jacobian's
        COO values (its m–u element matrices)."""
        B = self.assembler.pair_views(vals)[(self.multiplier, self.primal)]   # (nc, nm, 1, nu, k)
        nc, nm, _, nu, k = B.shape
        Bf = B.reshape(nc, nm, nu * k)
        return np.matmul(np.swapaxes(Bf, 1, 2), Bf / self.W[:, :, None]).reshape(nc, nu, k, nu, k)

    def values(self, vals: np.ndarray) -> np.ndarray:
        D = self.element_matrices(vals)
        out = vals.copy()
        Kuu = self.assembler.pair_views(out)[(self.primal, self.primal)]  # (nc, nu, k, nu, k)
        if self.gamma is None:
            self.gamma = self._gamma(Kuu, D)
        Kuu += self.gamma * D
        return out

    def _gamma(self, Kuu, D) -> float:
        da = float(np.abs(np.einsum("cikik->", Kuu)))
        dd = float(np.einsum("cikik->", D))
        if self.comm is not None and self.comm.Get_size() > 1:
            da, dd = self.comm.allreduce(np.array([da, dd]), op=MPI.SUM)
        return GAMMA_FACTOR * da / dd if dd > 0 else 1.0


class _Augmented:
    """A_γ x = A_uu x + γ Bᵀ (W⁻¹ (B x)), matrix-free (a Python Mat context)."""

    def __init__(self, pc):
        self.pc = pc

    def mult(self, mat, x, y):
        p = self.pc
        p.Auu.mult(x, y)
        p.B.mult(x, p.tm)
        p.tm.pointwiseMult(p.tm, p.winv)
        p.Bt.mult(p.tm, p.tu)             # Bᵀ kept as a matrix: a parallel multTranspose
        y.axpy(p.gamma(), p.tu)           # scatters in reverse and scaled no better than 1.07x on 2 ranks


class AugmentedLagrangianPC:
    """The Python PC context (pc_type python; module docstring). `bind` gives it the fields'
    index sets, u's near-nullspace, W and γ (core/solvers.py `configure`)."""

    def __init__(self):
        self.bound = False
        self.Auu = self.As = self.Arr = self.Aru = self.B = self.Bt = None
        self.ku = self.kr = None

    def bind(self, is_u, is_r, is_m, nullspace, w: PETSc.Vec, augmentation: ElementAugmentation, prefix: str):
        self.is_u, self.is_r, self.is_m = is_u, is_r, is_m
        self.nullspace = nullspace
        self.winv = w.copy()
        self.winv.reciprocal()
        self.augmentation = augmentation
        self.prefix = prefix
        self.bound = True

    def gamma(self) -> float:
        return float(self.augmentation.gamma)

    def sub_ksps(self) -> list:
        return [k for k in (self.ku, self.kr) if k is not None]

    def setUp(self, pc):
        if not self.bound:
            raise RuntimeError("cellmig's augmented-Lagrangian PC needs its fields (core/solvers.py configure)")
        A, P = pc.getOperators()
        self.Auu = A.createSubMatrix(self.is_u, self.is_u, submat=self.Auu)
        self.As = P.createSubMatrix(self.is_u, self.is_u, submat=self.As)
        self.Arr = A.createSubMatrix(self.is_r, self.is_r, submat=self.Arr)
        self.Aru = A.createSubMatrix(self.is_r, self.is_u, submat=self.Aru)
        self.B = A.createSubMatrix(self.is_m, self.is_u, submat=self.B)
        if self.Bt is not None:
            self.Bt.destroy()
        self.Bt = self.B.transpose(PETSc.Mat())          # a new matrix (no argument: in place)
        self.As.setNearNullSpace(self.nullspace)
        comm = A.getComm()
        if self.ku is None:
            self.tm, self.tu = self.B.createVecLeft(), self.Auu.createVecLeft()
            self.Ag = PETSc.Mat().createPython(self.Auu.getSizes(), _Augmented(self), comm=comm)
            self.Ag.setUp()
            self.ku = self._ksp(comm, "al_u_", "cg", U_RTOL)
            self.kr = self._ksp(comm, "al_r_", "gmres", R_RTOL)
            self.yu, self.yr = self.Auu.createVecLeft(), self.Arr.createVecLeft()
            self.rr, self.ym = self.Arr.createVecLeft(), self.B.createVecLeft()
        self.ku.setOperators(self.Ag, self.As)
        self.kr.setOperators(self.Arr)
        self.ku.setUp()
        self.kr.setUp()

    def _ksp(self, comm, name, ksp_type, rtol):
        """An inner solve: these settings, then the options under its prefix (core/solvers.py
        writes cellmig's defaults there through core/options.py; the user's win)."""
        k = PETSc.KSP().create(comm=comm)
        k.setOptionsPrefix(self.prefix + name)
        k.setType(ksp_type)
        k.setTolerances(rtol=rtol, max_it=100)
        k.getPC().setType("gamg")
        k.setFromOptions()
        return k

    def apply(self, pc, x, y):
        xu, xr, xm = x.getSubVector(self.is_u), x.getSubVector(self.is_r), x.getSubVector(self.is_m)
        self.ku.solve(xu, self.yu)
        self.Aru.mult(self.yu, self.rr)
        self.rr.aypx(-1.0, xr)                                  # r_r − A_ru y_u
        self.kr.solve(self.rr, self.yr)
        self.B.mult(self.yu, self.ym)
        self.ym.aypx(-1.0, xm)                                  # r_m − B y_u
        self.ym.pointwiseMult(self.ym, self.winv)
        self.ym.scale(-SCHUR * self.gamma())
        x.restoreSubVector(self.is_u, xu)
        x.restoreSubVector(self.is_r, xr)
        x.restoreSubVector(self.is_m, xm)
        for iset, v in ((self.is_u, self.yu), (self.is_r, self.yr), (self.is_m, self.ym)):
            sub = y.getSubVector(iset)
            v.copy(sub)
            y.restoreSubVector(iset, sub)

    def view(self, pc, viewer=None):
        pass

    def destroy(self, pc):
        """PETSc destroys the PC: free what this context made (the matrix-free A_γ holds this
        context, a cycle through C that Python's collector cannot see)."""
        for name in ("ku", "kr", "Ag", "Auu", "As", "Arr", "Aru", "B", "Bt", "tm", "tu", "yu", "yr", "rr", "ym", "winv"):
            obj = getattr(self, name, None)
            if obj is not None:
                try:
                    obj.destroy()
                except Exception:
                    pass
                setattr(self, name, None)
        self.bound = False
