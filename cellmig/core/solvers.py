"""The linear solver of a Newton step: direct for small systems, block-preconditioned Krylov
for large ones, chosen by size (the sizes where one overtakes the other: docs/solvers.md).

- below `direct_max_dofs` unknowns: LU (MUMPS where it exists; PETSc's own for small serial
  systems without a saddle point);
- above, a system without a saddle point (the membrane, the strip: fields u, p):
  GMRES + multiplicative fieldsplit u | p, GAMG on each block, the u block with the rigid-body
  modes as GAMG's near-nullspace;
- above, a saddle point (the solid: u, p, Π): FGMRES + the augmented-Lagrangian block
  preconditioner of core/augmented.py (u by CG + GAMG on the augmented block, p by GMRES +
  GAMG, Π from the augmented Schur complement), whose outer iterations do not grow with the
  mesh; the preconditioning matrix is the Jacobian with its u–u block augmented element-wise
  (Problem.P). The earlier Schur fieldsplit with the pressure mass matrix
  (`schur_fieldsplit_options`, `schur_scale`) stays available through options.

In 3D with a direct solve, Newton keeps its Jacobian (and so the factor) while it contracts
(`JacobianReuse`, `jacobian_reuse`), takes full steps and starts from an extrapolated guess
(`newton_options`): docs/solvers.md, "Newton in 3D".

The options are PETSc options (a dict) and go through core/options.py like every default:
`solver.petsc_options` in a config and the command line win over them. The splits themselves
(index sets, near-nullspace, mass matrix) are objects, not options: `configure` attaches them
after set-from-options, and only where the PC in force is a fieldsplit with no splits the user
defined (`pc_fieldsplit_*_fields` options), so a user's own fieldsplit is left alone.
"""
from __future__ import annotations

import os

import numpy as np
from petsc4py import PETSc

# Above this many global unknowns the default is iterative: about where the iterative solve
# of a membrane step overtakes MUMPS (sooner on 2 ranks than on 1). The saddle point (solid)
# stays direct to 2e5: its preconditioner's inner solves keep the iterative solve slower than
# MUMPS far beyond the membrane's crossing, and only MUMPS's factorisation grows like N² (the
# iterative step like N). The measurements: docs/solvers.md, "Numbers behind the code".
# CELLMIG_DIRECT_MAX_DOFS overrides it (tests: a small threshold instead of a big mesh).
DIRECT_MAX_DOFS = {("plain", 1): 500_000, ("plain", 2): 50_000, ("saddle", 1): 200_000, ("saddle", 2): 200_000}


def direct_max_dofs(saddle: bool, comm_size: int = 1) -> int:
    env = os.environ.get("CELLMIG_DIRECT_MAX_DOFS")
    if env:
        return int(float(env))
    return DIRECT_MAX_DOFS[("saddle" if saddle else "plain", 1 if comm_size == 1 else 2)]


def has_external_package(name: str) -> bool:
    try:
        return bool(PETSc.Sys.hasExternalPackage(name))
    except AttributeError:  # very old petsc4py
        return False


def direct_options(comm_size: int, ndofs: int, saddle: bool) -> dict[str, str]:
    """A direct solve: MUMPS where it exists (in parallel; in serial beyond a few thousand
    dofs, where its fill-reducing orderings beat PETSc's own LU several times over; and
    for saddle-point systems, whose zero diagonal block PETSc's LU cannot pivot through);
    PETSc's LU for small serial systems, where MUMPS's set-up costs more."""
    opts = {"ksp_type": "preonly", "pc_type": "lu"}
    if comm_size == 1 and (ndofs > 5000 or saddle) and has_external_package("mumps"):
        opts["pc_factor_mat_solver_type"] = "mumps"
    elif comm_size == 1 and saddle:
        raise RuntimeError("a saddle-point system (e.g. the mixed u–Π solid) needs a pivoting direct solver: "
                           "this PETSc has no MUMPS; build PETSc with MUMPS or give solver.petsc_options "
                           "(e.g. pc_type: fieldsplit, pc_fieldsplit_type: schur)")
    if comm_size > 1:
        if has_external_package("mumps"):
            opts["pc_factor_mat_solver_type"] = "mumps"
        else:  # a petsc4py built without MUMPS: an iterative fallback that always exists
            opts = {"ksp_type": "gmres", "pc_type": "bjacobi", "sub_pc_type": "lu",
                    "ksp_rtol": "1e-12", "ksp_max_it": "2000"}
    return opts


# GAMG on one block: smoothed aggregation, Chebyshev/Jacobi smoothing (PETSc's defaults),
# one V-cycle per application
_GAMG = {"ksp_type": "preonly", "pc_type": "gamg", "pc_gamg_threshold": "0.01",
         "mg_levels_ksp_max_it": "2"}


def _prefixed(prefix: str, opts: dict) -> dict:
    return {prefix + k: v for k, v in opts.items()}


# the Jacobian is rebuilt every second Newton iteration, across steps too: assembly is most
# of a large step's cost, and the few more iterations a lagged Newton needs cost less than
# the assemblies it saves (docs/solvers.md, below its first table)
_LAG = {"snes_lag_jacobian": "2", "snes_lag_jacobian_persists": "true"}
# the outer Krylov solve's restart and tolerances (iterative_options's docstring)
_KRYLOV = {"ksp_gmres_restart": "100", "ksp_rtol": "1e-9", "ksp_atol": "1e-14", "ksp_max_it": "1000"}


def _up_fieldsplit() -> dict[str, str]:
    """A multiplicative fieldsplit u | p, one GAMG V-cycle per block."""
    opts = {"pc_type": "fieldsplit", "pc_fieldsplit_type": "multiplicative"}
    opts.update(_prefixed("fieldsplit_u_", _GAMG))
    opts.update(_prefixed("fieldsplit_p_", _GAMG))
    return opts


def iterative_options(saddle: bool) -> dict[str, str]:
    """Block-preconditioned Krylov (module docstring). The relative tolerance is tight
    (1e-9): Newton's own tolerances (1e-10) are absolute and relative to the residual, and
    a looser linear solve costs more Newton iterations than it saves Krylov ones."""
    if not saddle:
        return {"ksp_type": "gmres", **_KRYLOV, **_up_fieldsplit(), **_LAG}
    # the saddle point: FGMRES (the preconditioner has inner Krylov solves) + the
    # augmented-Lagrangian block preconditioner (core/augmented.py)
    return {"ksp_type": "fgmres", **_KRYLOV, "pc_type": "python", "pc_python_type": AUGMENTED_PC,
            # its inner solves (their tolerances: core/augmented.py)
            "al_u_ksp_type": "cg", "al_u_ksp_rtol": "0.3", "al_u_ksp_max_it": "100", "al_u_pc_type": "gamg",
            "al_r_ksp_type": "gmres", "al_r_ksp_rtol": "0.1", "al_r_ksp_max_it": "100", "al_r_pc_type": "gamg",
            "al_r_pc_gamg_threshold": "0.05", **_LAG}


AUGMENTED_PC = "cellmig.core.augmented.AugmentedLagrangianPC"


def schur_fieldsplit_options() -> dict[str, str]:
    """The saddle point's earlier iterative default, kept for comparison (docs/solvers.md):
    Schur fieldsplit {u, p} | Π, the {u, p} block by the u | p GAMG fieldsplit, the Schur
    complement preconditioned by the pressure mass matrix."""
    return {"ksp_type": "fgmres", **_KRYLOV, "pc_type": "fieldsplit", "pc_fieldsplit_type": "schur",
            "pc_fieldsplit_schur_fact_type": "lower", "pc_fieldsplit_schur_precondition": "user",
            "fieldsplit_up_ksp_type": "preonly", "fieldsplit_Pi_ksp_type": "preonly",
            "fieldsplit_Pi_pc_type": "jacobi", **_prefixed("fieldsplit_up_", _up_fieldsplit()), **_LAG}


def choose(comm_size: int, ndofs: int, saddle: bool, fields=("u", "p")) -> tuple[str, dict[str, str]]:
    """("direct" | "iterative", the PETSc options of that choice) for a system of `ndofs`
    global unknowns of the named fields (a system without both u and p — polarisation alone —
    is one scalar-like block: GMRES + GAMG)."""
    if ndofs <= direct_max_dofs(saddle, comm_size):
        return "direct", direct_options(comm_size, ndofs, saddle)
    if not {"u", "p"} <= set(fields):
        return "iterative", {"ksp_type": "gmres", "ksp_rtol": "1e-9", "ksp_atol": "1e-14", "ksp_max_it": "1000",
                             "pc_type": "gamg"}
    return "iterative", iterative_options(saddle)


# -- the objects behind the options ------------------------------------------------------
def rigid_body_modes(layout, field: str = "u") -> list[PETSc.Vec]:
    """The rigid-body motions of a vector field (2D: 2 translations + 1 rotation; 3D: 3 + 3)
    as global vectors of the whole system (zero on the other fields, constrained dofs left
    out), about the centroid of the nodes so that the vectors are well scaled."""
    dm = layout.dm if hasattr(layout, "dm") else layout.mesh.dm
    idx, xy, _pts = layout.field_slices_of_local(field)       # (n, ncomp) local dofs, (n, dim) coords
    dim = xy.shape[1]
    ncomp = idx.shape[1]
    x = xy - xy.mean(axis=0) if len(xy) else xy
    scale = float(np.abs(x).max()) if len(x) else 1.0
    scale = layout.mesh.comm.allreduce(scale, op=_mpi_max())
    x = x / (scale or 1.0)
    modes = []
    for k in range(ncomp):
        m = np.zeros((len(idx), ncomp))
        m[:, k] = 1.0
        modes.append(m)
    if dim == 2 and ncomp == 2:
        modes.append(np.stack([-x[:, 1], x[:, 0]], axis=1))
    elif dim == 3 and ncomp == 3:
        for a, b in ((0, 1), (1, 2), (2, 0)):
            m = np.zeros((len(idx), 3))
            m[:, a], m[:, b] = -x[:, b], x[:, a]
            modes.append(m)
    out = []
    lv = dm.createLocalVec()
    for m in modes:
        la = lv.getArray()
        la[:] = 0.0
        la[idx.ravel()] = m.ravel()
        g = dm.createGlobalVec()
        g.set(0.0)
        dm.localToGlobal(lv, g, addv=PETSc.InsertMode.INSERT)
        out.append(g)
    lv.destroy()
    return out


def rigid_body_modes_on(layout, is_u: PETSc.IS) -> list[PETSc.Vec]:
    """The rigid-body modes of u as vectors of u's own block (the index set is_u): the near-
    nullspace of a u block's GAMG."""
    out = []
    for g in rigid_body_modes(layout, "u"):
        sub = g.getSubVector(is_u)
        out.append(sub.copy())
        g.restoreSubVector(is_u, sub)
        g.destroy()
    return out


def _mpi_max():
    from mpi4py import MPI
    return MPI.MAX


def _orthonormal(vecs: list[PETSc.Vec]) -> list[PETSc.Vec]:
    """Modified Gram–Schmidt (MatNullSpace wants orthonormal vectors); drops dependent ones
    (a mode that the constraints remove, e.g. u_y on symmetry sides)."""
    out = []
    for v in vecs:
        for q in out:
            v.axpy(-v.dot(q), q)
        n = v.norm()
        if n > 1e-10 * np.sqrt(max(v.getSize(), 1)):
            v.scale(1.0 / n)
            out.append(v)
        else:
            v.destroy()
    return out


def near_nullspace(vecs: list[PETSc.Vec], comm) -> PETSc.NullSpace:
    return PETSc.NullSpace().create(constant=False, vectors=_orthonormal(vecs), comm=comm)


def field_index_sets(layout) -> dict[str, PETSc.IS]:
    """Each field's owned global indices, sorted, from the DM's field decomposition (the
    caller destroys them)."""
    fnames, ises, dms = layout.mesh.dm.createFieldDecomposition()
    for d in dms or ():
        if d is not None:
            d.destroy()
    return dict(zip(fnames, ises))


def field_is(layout, names) -> PETSc.IS:
    """The global indices (owned) of the given fields, sorted."""
    by = field_index_sets(layout)
    idx = np.sort(np.concatenate([by[n].getIndices() for n in names])).astype(PETSc.IntType)
    for i in by.values():
        i.destroy()
    return PETSc.IS().createGeneral(idx, comm=layout.mesh.comm)


def _sub_is(outer: PETSc.IS, inner: PETSc.IS) -> PETSc.IS:
    """`inner` (global indices, a subset of `outer`) as positions in `outer`'s numbering
    (the sub-matrix's global numbering: rank by rank in order)."""
    comm = outer.getComm().tompi4py()
    o = outer.getIndices()
    start = comm.exscan(len(o)) or 0
    pos = np.searchsorted(o, inner.getIndices())
    return PETSc.IS().createGeneral((pos + start).astype(PETSc.IntType), comm=comm)


def _user_defined_splits(pc_prefix: str) -> bool:
    db = PETSc.Options()
    return any(k.startswith(pc_prefix + "pc_fieldsplit_") and k.endswith(("_fields", "_fields_col"))
               for k in db.getAll())


def pressure_mass(layout, field: str, is_field: PETSc.IS, scale: float) -> PETSc.Mat:
    """scale × the mass matrix of a scalar P1 field (tetrahedra or triangles), on that field's
    own global numbering (the Schur complement's): assembled into a system-sized matrix that
    holds only the field's block, then extracted."""
    m = layout.mesh
    comm = m.comm
    if layout.fields[layout.index[field]].degree != 1:
        raise NotImplementedError("the pressure mass matrix is built for a P1 pressure")
    dofs = layout.cell_dofs[field]                       # (nc, d+1) local dofs
    X = m.vertex_coords[m.cell_vertices - m.vStart]      # (nc, d+1, d)
    d = m.dim
    vol = np.abs(np.linalg.det(X[:, 1:, :] - X[:, :1, :])) / (2.0 if d == 2 else 6.0)
    nb = d + 1
    local = (np.ones((nb, nb)) + np.eye(nb)) / ((nb + 1) * nb)   # ∫ φi φj dx / |K| = (1+δij)/((d+1)(d+2))
    vals = (scale * vol[:, None, None] * local[None]).ravel()
    I = np.repeat(dofs, nb, axis=1).ravel().astype(PETSc.IntType)
    J = np.tile(dofs, (1, nb)).ravel().astype(PETSc.IntType)
    dm = m.dm
    g = dm.createGlobalVec()
    n = g.getLocalSize()
    g.destroy()
    full = PETSc.Mat().create(comm=comm)
    full.setSizes(((n, None), (n, None)))
    full.setType("aij")
    full.setLGMap(layout.lgmap, layout.lgmap)
    full.setPreallocationCOOLocal(I, J)                  # constrained dofs map negative: dropped
    full.setValuesCOO(vals, addv=PETSc.InsertMode.ADD_VALUES)
    full.assemble()
    M = full.createSubMatrix(is_field, is_field)
    full.destroy()
    return M


class Splits:
    """The index sets, near-nullspace and Schur preconditioning matrix of the default
    fieldsplit, kept alive for the solver's life (PETSc holds references, the Python side
    must not drop them first)."""

    def __init__(self):
        self.objects = []
        self.augmentation = None    # the augmented-Lagrangian PC's preconditioning values (core/augmented.py)

    def destroy(self):
        for o in self.objects:
            try:
                o.destroy()
            except Exception:
                pass
        self.objects = []


def configure(ksp: PETSc.KSP, layout, saddle: bool, schur_scale: float = 1.0, prefix: str = "",
              assembler=None, augmentation=None) -> Splits | None:
    """After setFromOptions: give the default fieldsplit its splits, or the saddle point's
    augmented-Lagrangian PC its fields (module docstring). Does nothing unless the PC in
    force is one of those over this layout's fields u, p (and Π), with no user-defined splits."""
    pc = ksp.getPC()
    if pc.getType() == "python" and saddle:
        return _bind_augmented(pc, layout, prefix, assembler, augmentation)
    if pc.getType() != "fieldsplit" or _user_defined_splits(prefix):
        return None
    names = [f.name for f in layout.fields]
    if not ({"u", "p"} <= set(names)):
        return None
    comm = layout.mesh.comm
    keep = Splits()
    is_u = field_is(layout, ["u"])
    is_p = field_is(layout, ["p"])
    modes_u = rigid_body_modes_on(layout, is_u)
    ns = near_nullspace(modes_u, comm)
    keep.objects += [is_u, is_p, ns] + modes_u
    db = PETSc.Options()
    schur = db.getString(prefix + "pc_fieldsplit_type", "") == "schur"
    if saddle and "Pi" in names and schur and len(names) == 3:
        is_up = field_is(layout, ["u", "p"])
        is_pi = field_is(layout, ["Pi"])
        su, sp = _sub_is(is_up, is_u), _sub_is(is_up, is_p)
        su.compose("nearnullspace", ns)
        pc.setFieldSplitIS(("up", is_up), ("Pi", is_pi))
        keep.objects += [is_up, is_pi, su, sp]
        if db.getString(prefix + "pc_fieldsplit_schur_precondition", "") == "user":
            Mp = pressure_mass(layout, "Pi", is_pi, schur_scale)
            pc.setFieldSplitSchurPreType(PETSc.PC.FieldSplitSchurPreType.USER, Mp)
            keep.objects.append(Mp)
        # the {u, p} block is itself a u | p fieldsplit (its KSP exists once the split is set)
        # (PCFieldSplitGetSubKSP of a Schur split refuses before set-up; its generic form
        # lists the splits' KSPs, which exist as soon as the splits do)
        pc.setFieldSplitType(PETSc.PC.CompositeType.ADDITIVE)
        ipc = pc.getFieldSplitSubKSP()[0].getPC()
        pc.setFieldSplitType(PETSc.PC.CompositeType.SCHUR)
        if db.getString(prefix + "fieldsplit_up_pc_type", "") == "fieldsplit":
            ipc.setType("fieldsplit")
            ipc.setFieldSplitIS(("u", su), ("p", sp))
        return keep
    if len(names) == 2:
        is_u.compose("nearnullspace", ns)
        pc.setFieldSplitIS(("u", is_u), ("p", is_p))
        return keep
    return None


def _bind_augmented(pc, layout, prefix: str, assembler, augmentation=None) -> Splits | None:
    """The augmented-Lagrangian PC (core/augmented.py) of a saddle point whose multiplier
    constrains the vector field u: its index sets (u; the multiplier; the other fields), u's
    rigid-body modes as GAMG's near-nullspace, the multiplier's lumped mass, and the
    element-wise augmentation that makes the preconditioning matrix (Problem.P; `augmentation`:
    the problem's own where it has one already, so that P and every PC share one γ)."""
    from .augmented import AugmentedLagrangianPC, ElementAugmentation
    try:
        ctx = pc.getPythonContext()
    except Exception:
        return None
    if not isinstance(ctx, AugmentedLagrangianPC) or assembler is None:
        return None
    names = [f.name for f in layout.fields]
    pairs = set(assembler.pairs)
    multipliers = [n for n in names if (n, n) not in pairs]
    if len(multipliers) != 1 or "u" not in names or (multipliers[0], "u") not in pairs:
        raise ValueError(f"the augmented-Lagrangian PC needs one multiplier constraining u (fields {names})")
    m = multipliers[0]
    others = [n for n in names if n not in (m, "u")]
    comm = layout.mesh.comm
    keep = Splits()
    is_u, is_m = field_is(layout, ["u"]), field_is(layout, [m])
    is_r = field_is(layout, others)
    modes_u = rigid_body_modes_on(layout, is_u)
    ns = near_nullspace(modes_u, comm)
    Mm = pressure_mass(layout, m, is_m, 1.0)
    w = Mm.createVecLeft()
    ones = Mm.createVecRight()
    ones.set(1.0)
    Mm.mult(ones, w)                                   # the lumped mass of the multiplier
    keep.augmentation = augmentation or ElementAugmentation(assembler, m, "u", comm=comm)
    ctx.bind(is_u, is_r, is_m, ns, w, keep.augmentation, prefix)
    keep.objects += [is_u, is_m, is_r, ns, Mm, w, ones] + modes_u
    return keep


# -- Jacobian (and factor) reuse across Newton iterations and steps ------------------------
# Where a direct solve's factorisation costs many residuals (3D: MUMPS's factor grows like
# N², the residual like N), Newton keeps the last Jacobian and its factor while it contracts
# well — a modified Newton that converges linearly instead of quadratically but whose
# iterations cost a residual and a back-substitution. A new Jacobian is assembled (and
# factorised) when the residual norm fell by less than REUSE_CONTRACTION over the last
# iteration, when the shift of the time scheme (α/Δt) moved by more than REUSE_SHIFT_RTOL
# since the Jacobian in force was made, and at the first Newton iteration ever. The
# tolerances of Newton stay as they are: only the path to them changes (docs/solvers.md,
# "Newton in 3D").
REUSE_CONTRACTION = 0.5
REUSE_SHIFT_RTOL = 0.25
# the line search of `solver.line_search: auto` where the policy is in force: none (full
# steps). A modified Newton's full step is the one to take: bt's monotone test on ||F||
# rejects good full steps of the slab (its fields' residuals are of unlike scales; the
# incompressibility residual jumps at the first step) and its damped steps then contract so
# poorly that the policy refactorises at every one (docs/solvers.md, "Numbers behind the code")
REUSE_LINE_SEARCH = "basic"
DEFAULT_LINE_SEARCH = "bt"
# PETSc's own lagging: a value other than 1 keeps an older Jacobian (or preconditioner)
LAG_KEYS = ("snes_lag_jacobian", "snes_lag_preconditioner")
# the user's own lagging (any of these under the solver's prefix) replaces the policy
_LAG_KEYS = LAG_KEYS + ("snes_lag_jacobian_persists", "snes_lag_preconditioner_persists")


def newton_options(dim: int) -> dict[str, str]:
    """Options of the steps' Newton solves by dimension: in 3D the guess of a backward-Euler
    or θ step is extrapolated from the last step's rate (X_n + Δt Ẋ_n, PETSc's
    `ts_theta_initial_guess_extrapolate`; cellmig's BDF extrapolates always), which a
    modified Newton needs most: [40, 4, 4], 3 steps, Jacobian reuse: 2 Jacobians (23 Newton
    iterations) with it, 4 (15) without; full Newton: 11 iterations with it, 14 without."""
    return {"ts_theta_initial_guess_extrapolate": "true"} if dim == 3 else {}


class JacobianReuse:
    """The decision, at each Newton iteration, whether to assemble a new Jacobian (module
    comment above). Every input (the iteration number, the residual norm, the shift) is the
    same on every rank, so every rank takes the same decision without a reduction."""

    policy = "reuse-while-contracting"

    def __init__(self, contraction: float = REUSE_CONTRACTION, shift_rtol: float = REUSE_SHIFT_RTOL):
        self.contraction = float(contraction)
        self.trace = False       # print each decision (rank 0, CELLMIG_REUSE_TRACE)
        self.shift_rtol = float(shift_rtol)
        self.assembled = 0          # Jacobians assembled (each a new factorisation)
        self.reused = 0             # Newton iterations that kept the last one
        self._shift = None          # the shift of the Jacobian in force
        self._last_norm = None      # ||F|| at the previous Newton iteration of this solve

    def rebuild(self, snes, shift: float) -> bool:
        """True: assemble a new Jacobian now. Records the decision."""
        k = snes.getIterationNumber()
        fnorm = snes.getFunctionNorm()
        prev, self._last_norm = self._last_norm, fnorm
        if k == 0:
            prev = None             # a new solve: no contraction measured yet
        # past half of Newton's iterations, full Newton (its quadratic end), so that a slow
        # modified Newton never runs out of iterations and cuts the step (a cut would change
        # the time discretisation, not only the Newton path)
        late = k >= max(1, snes.getTolerances()[3] // 2)
        new = (self._shift is None or late
               or abs(shift - self._shift) > self.shift_rtol * abs(self._shift)
               or (prev is not None and not fnorm <= self.contraction * prev))
        if self.trace:
            print(f"jacobian reuse: it {k} |F| {fnorm:.3e} {'new' if new else 'kept'}", flush=True)
        if new:
            self._shift = float(shift)
            self.assembled += 1
        else:
            self.reused += 1
        return new

    def record(self) -> dict:
        return {"policy": self.policy, "contraction": self.contraction, "shift_rtol": self.shift_rtol,
                "assembled": self.assembled, "reused": self.reused}


def _direct(ksp_type: str, pc_type: str) -> bool:
    return ksp_type == "preonly" and pc_type in ("lu", "cholesky")


def factorisation_is_dear(ksp_type: str, pc_type: str, dim: int) -> bool:
    """A direct solve of a 3D problem: its factorisation costs many residuals (at [20, 2, 2]
    about 20 iterations' worth, at [40, 4, 4] 20–40; in 1D and 2D one to five), so Newton
    should keep a Jacobian, and its factor, while it contracts at all."""
    return _direct(ksp_type, pc_type) and dim == 3


def jacobian_reuse(ksp_type: str, pc_type: str, dim: int, given=(), prefix: str = "",
                   comm=None) -> tuple[JacobianReuse | None, str]:
    """The reuse policy for the solver in force, or None and why not: it applies to direct
    solves (`ksp_type` preonly, `pc_type` LU or Cholesky) of 3D problems, unless the user
    (`given`: the option keys of the config and the command line, prefix included) set any
    SNES lag option — then PETSc's lagging, or none (`snes_lag_jacobian 1`), is theirs."""
    if any(prefix + k in given for k in _LAG_KEYS):
        return None, "the user's snes_lag_* options"
    if not _direct(ksp_type, pc_type):
        return None, "not a direct solve"
    if not factorisation_is_dear(ksp_type, pc_type, dim):
        return None, f"{dim}D (the factorisation is cheap against assembly)"
    theta = float(os.environ.get("CELLMIG_REUSE_CONTRACTION") or REUSE_CONTRACTION)
    rank = 0
    if comm is not None and comm.Get_size() > 1:
        # rank 0's threshold everywhere: the decisions are collective (assembly, the factor),
        # and an environment need not reach every host alike (mpiexec forwards it only with -x)
        theta = comm.bcast(theta, root=0)
        rank = comm.Get_rank()
    reuse = JacobianReuse(theta)
    reuse.trace = rank == 0 and bool(os.environ.get("CELLMIG_REUSE_TRACE"))
    return reuse, ""
