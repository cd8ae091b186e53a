"""The linear solver chosen by size (core/solvers.py): direct below a threshold, block-
preconditioned Krylov above; both give the same answer; 1, 2 and 3 ranks give the same answer;
Krylov iterations per Newton step do not grow with the mesh. Small meshes, the threshold
lowered through CELLMIG_DIRECT_MAX_DOFS (the switch itself, not its measured value)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from mpi4py import MPI

from cellmig.core.timestepping import TimeIntegrator, TimeSettings
from conftest import ENV, ROOT, whole_machine
import mms
CONFIGS = os.path.join(ROOT, "configs")
MEMBRANE = ("membrane_strip.yaml", ["domain.cells=[40, 4]", "time.dt=60 s", "time.end=180 s"])
SLAB = ("slab_strip.yaml", ["domain.cells=[10, 1, 1]", "time.dt=10 min", "time.end=20 min"])


def _sim(scene, sets, petsc_options=None, comm=None):
    from mpi4py import MPI

    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    cfg, _ = load_config(os.path.join(CONFIGS, scene), sets + ["output.fields=false", "output.figures=false"])
    if petsc_options is not None:
        cfg.setdefault("solver", {})["petsc_options"] = petsc_options
    return Simulation(cfg, None, comm or MPI.COMM_WORLD)


def _run(scene, sets, petsc_options=None):
    sim = _sim(scene, sets, petsc_options)
    info = sim.run()
    out = {"X": sim.X.getArray().copy(), "info": info, "solver": sim.solver_info,
           "krylov": sim.krylov_iterations, "dofs": sim.layout.nglobal}
    sim.destroy()
    return out


def test_the_choice_switches_at_the_threshold(monkeypatch):
    from cellmig.core import solvers
    monkeypatch.setenv("CELLMIG_DIRECT_MAX_DOFS", "1000")
    assert solvers.choose(1, 1000, False)[0] == "direct"
    assert solvers.choose(1, 1001, False)[0] == "iterative"
    assert solvers.choose(2, 1001, True)[0] == "iterative"
    assert solvers.choose(1, 1001, False)[1]["pc_type"] == "fieldsplit"
    assert solvers.choose(1, 1001, True)[1]["pc_python_type"] == solvers.AUGMENTED_PC
    monkeypatch.delenv("CELLMIG_DIRECT_MAX_DOFS")
    # the measured defaults: in parallel the membrane switches earlier than in serial
    assert solvers.direct_max_dofs(False, 2) < solvers.direct_max_dofs(False, 1)
    assert solvers.choose(2, solvers.direct_max_dofs(False, 2) + 1, False)[0] == "iterative"
    assert solvers.choose(1, solvers.direct_max_dofs(False, 2) + 1, False)[0] == "direct"


def test_run_records_the_choice_and_the_config_overrides_it(monkeypatch):
    scene, sets = MEMBRANE[0], ["domain.cells=[10, 2]", "time.dt=60 s", "time.end=60 s"]
    monkeypatch.setenv("CELLMIG_DIRECT_MAX_DOFS", "10")
    it = _run(scene, sets)
    assert it["solver"]["pc_type"] == "fieldsplit" and it["solver"]["ksp_type"] == "gmres"
    assert [s["pc_type"] for s in it["solver"]["sub"]] == ["gamg", "gamg"]
    assert it["solver"]["choice"]["default"] == "iterative" and not it["solver"]["choice"]["default_replaced"]
    assert it["krylov"] > it["info"]["newton"]
    user = _run(scene, sets, {"ksp_type": "preonly", "pc_type": "lu"})      # solver.petsc_options wins
    assert user["solver"]["pc_type"] == "lu" and user["solver"]["choice"]["default_replaced"]
    monkeypatch.setenv("CELLMIG_DIRECT_MAX_DOFS", "1000000")
    d = _run(scene, sets)
    assert d["solver"]["pc_type"] == "lu" and d["solver"]["choice"]["default"] == "direct"


@pytest.mark.parametrize("scene,sets", [MEMBRANE, SLAB], ids=["membrane", "slab"])
def test_iterative_and_direct_agree(scene, sets, monkeypatch):
    monkeypatch.setenv("CELLMIG_DIRECT_MAX_DOFS", "1000000000")
    d = _run(scene, sets)
    monkeypatch.setenv("CELLMIG_DIRECT_MAX_DOFS", "0")
    it = _run(scene, sets)
    assert d["solver"]["pc_type"] == "lu" and it["solver"]["pc_type"] in ("fieldsplit", "python")
    scale = np.abs(d["X"]).max()
    # Newton stops at 1e-10 (absolute, the residual), the Krylov solve at 1e-9 relative
    assert np.abs(it["X"] - d["X"]).max() <= 1e-8 * scale
    assert it["krylov"] > it["info"]["newton"]          # it was iterative


def test_krylov_iterations_do_not_grow_with_the_mesh(monkeypatch):
    """Membrane: N → 16 N unknowns and more (cells [40, 4] → [175, 18]: 640 → 12 600), iterations
    per Newton step ≤ 1.5× (measured 10.1 → 14.5; the growth flattens above: 14.5 at 12 600,
    15.6 at 2e5 — benchmarks/scaling.py)."""
    monkeypatch.setenv("CELLMIG_DIRECT_MAX_DOFS", "0")
    per = []
    for cells in ("[40, 4]", "[175, 18]"):
        r = _run(MEMBRANE[0], [f"domain.cells={cells}", "time.dt=60 s", "time.end=120 s"])
        per.append((r["dofs"], r["krylov"] / r["info"]["newton"]))
    (n0, k0), (n1, k1) = per
    assert n1 / n0 >= 16
    assert k1 <= 1.5 * k0, per


# -- the saddle point's augmented-Lagrangian preconditioner (core/augmented.py) ---------------------
def test_the_element_wise_augmentation_is_positive_and_bounds_the_assembled_one():
    """P − J = γ Σ_K B_Kᵀ W_K⁻¹ B_K on the u–u block only: symmetric, positive semi-definite,
    and at least the assembled γ Bᵀ W⁻¹ B (Σ_K x_K²/w_K ≥ (Σ_K x_K)² / Σ_K w_K), which is
    what makes GAMG on it a preconditioner for the augmented block."""
    import scipy.sparse
    from petsc4py import PETSc

    from cellmig.core import augmented, solvers
    sim = _sim(SMALL_SLAB[0], SMALL_SLAB[1])
    lay, asm = sim.layout, sim.problem.assembler
    rng = np.random.default_rng(3)
    U = 0.05 * rng.standard_normal(lay.nlocal)           # a deformed state: F ≠ I, Π ≠ 0
    vals = asm.jacobian_values(0.0, U, np.zeros_like(U), 1.0 / 600.0)
    aug = augmented.ElementAugmentation(asm, "Pi", "u")
    pvals = aug.values(vals)

    def assembled(v):
        M = asm.create_matrix()
        M.setValuesCOO(v)
        M.assemble()
        i, j, a = M.getValuesCSR()
        out = scipy.sparse.csr_matrix((a, j, i), shape=M.getSize())
        M.destroy()
        return out
    J, P = assembled(vals), assembled(pvals)
    idx = {n: solvers.field_is(lay, [n]).getIndices() for n in ("u", "p", "Pi")}
    G = (P - J).toarray() / aug.gamma
    u = idx["u"]
    off = np.ones(G.shape, bool)
    off[np.ix_(u, u)] = False
    assert np.abs(G[off]).max() == 0.0                   # only the u–u block changed
    D = G[np.ix_(u, u)]
    assert np.abs(D - D.T).max() <= 1e-12 * np.abs(D).max()
    assert np.linalg.eigvalsh(D).min() >= -1e-10 * np.abs(D).max()
    B = J.toarray()[np.ix_(idx["Pi"], u)]
    Mm = solvers.pressure_mass(lay, "Pi", solvers.field_is(lay, ["Pi"]), 1.0)
    w = Mm.getValuesCSR()
    W = np.asarray(scipy.sparse.csr_matrix((w[2], w[1], w[0]), shape=Mm.getSize()).sum(axis=1)).ravel()
    Ga = B.T @ (B / W[:, None])
    assert np.linalg.eigvalsh(D - Ga).min() >= -1e-10 * np.abs(D).max()
    assert np.abs(Ga).max() > 0.1 * np.abs(D).max()      # the bound is not empty
    # γ: GAMMA_FACTOR × the mean |diagonal| of the u–u element matrices over the augmentation's
    K = asm.pair_views(vals)[("u", "u")]
    Bf = asm.pair_views(vals)[("Pi", "u")]
    ratio = np.abs(np.einsum("cikik->", K)) / np.einsum("cmkil,cmkil->", Bf / aug.W[:, :, None, None, None], Bf)
    assert aug.gamma == pytest.approx(augmented.GAMMA_FACTOR * ratio, rel=1e-12)
    Mm.destroy()
    sim.destroy()


def test_slab_krylov_iterations_do_not_grow_with_the_mesh(monkeypatch):
    """The slab's augmented-Lagrangian solve: 707 → 15 203 unknowns (21×), outer iterations per
    Newton step ≤ 1.5× (measured 40.6 → 47.8; the Schur fieldsplit with the pressure mass
    matrix before it: 69 at 707, 160 at 4 794, 261 at 34 874, docs/solvers.md)."""
    monkeypatch.setenv("CELLMIG_DIRECT_MAX_DOFS", "0")
    per = []
    for cells in ("[10, 1, 1]", "[30, 3, 3]"):
        r = _run(SLAB[0], [f"domain.cells={cells}", "time.dt=10 min", "time.end=10 min"])
        assert r["solver"]["pc_type"] == "python"
        per.append((r["dofs"], r["krylov"] / r["info"]["newton"]))
    (n0, k0), (n1, k1) = per
    assert n1 / n0 >= 16
    assert k1 <= 1.5 * k0, per


# -- Jacobian (and factor) reuse: 3D direct solves ------------------------------------------------
SMALL_SLAB = ("slab_strip.yaml", ["domain.cells=[6, 2, 2]", "time.dt=10 min", "time.end=20 min"])


class _FakeSNES:
    """What JacobianReuse reads of a SNES: the iteration, ||F|| and the iteration limit."""

    def __init__(self, max_it=25):
        self.k, self.fnorm, self.max_it = 0, 1.0, max_it

    def getIterationNumber(self):
        return self.k

    def getFunctionNorm(self):
        return self.fnorm

    def getTolerances(self):
        return (1e-10, 1e-10, 1e-13, self.max_it)


def test_the_reuse_policy_decides_by_contraction_shift_and_iteration():
    from cellmig.core.solvers import JacobianReuse
    r, snes = JacobianReuse(contraction=0.5, shift_rtol=0.25), _FakeSNES()
    decide = []
    for k, fnorm, shift in [(0, 1.0, 1.0),      # the first Jacobian ever: new
                            (1, 0.4, 1.0),      # contracted 2.5x: kept
                            (2, 0.3, 1.0),      # 0.75 > 0.5: new
                            (3, 0.01, 1.0),     # kept
                            (0, 2.0, 1.1),      # a new step, shift within 25 %: kept
                            (1, 1.5, 1.1),      # poor contraction: new
                            (0, 1.0, 2.0),      # the step changed (shift x2): new
                            (1, 1e-3, 2.0),     # kept
                            (12, 1e-6, 2.0)]:   # past half of snes_max_it (25): full Newton
        snes.k, snes.fnorm = k, fnorm
        decide.append(r.rebuild(snes, shift))
    assert decide == [True, False, True, False, False, True, True, False, True]
    assert (r.assembled, r.reused) == (5, 4)
    assert r.record()["policy"] == "reuse-while-contracting"


def test_the_reuse_policy_applies_to_3d_direct_solves_only():
    from cellmig.core.solvers import jacobian_reuse
    assert jacobian_reuse("preonly", "lu", 3)[0] is not None
    assert jacobian_reuse("preonly", "lu", 2)[0] is None                  # 1D, 2D: full Newton
    assert jacobian_reuse("fgmres", "fieldsplit", 3)[0] is None           # the iterative path lags its own way
    assert jacobian_reuse("preonly", "lu", 3, {"snes_lag_jacobian"})[0] is None    # the user's lag wins
    assert jacobian_reuse("preonly", "lu", 3, {"x_snes_lag_preconditioner"}, "x_")[0] is None


def _reuse_run(sets, petsc_options=None):
    from petsc4py import PETSc
    PETSc.Log.begin()
    ev = PETSc.Log.Event("MatLUFactorNum")
    before = ev.getPerfInfo()["count"]
    sim = _sim(SMALL_SLAB[0], SMALL_SLAB[1] + sets, petsc_options)
    info = sim.run()
    from mpi4py import MPI
    summary = sim.summary()
    r = {"info": info, "solver": sim.solver_info, "X": sim.X.getArray().copy(), "size": MPI.COMM_WORLD.size,
         "edges": np.array([float(summary[k]) for k in ("x_min", "x_max", "disp_left", "disp_right")]),
         "factorisations": MPI.COMM_WORLD.allreduce(ev.getPerfInfo()["count"] - before, op=MPI.MAX)}
    sim.destroy()
    return r


def _check_reuse_keeps_the_answer():
    full = _reuse_run([], {"snes_lag_jacobian": 1})          # the user's lag: full Newton, bt
    reuse = _reuse_run([])
    rec = reuse["solver"]["choice"]["jacobian_reuse"]
    assert full["solver"]["choice"]["jacobian_reuse"]["policy"] == "none"
    assert full["solver"]["choice"]["jacobian_reuse"]["assembled"] == full["info"]["newton"]
    assert full["solver"]["line_search"] == "bt" and full["factorisations"] == full["info"]["newton"]
    # the policy is in force: fewer Jacobians than Newton iterations, no line search, and a
    # kept Jacobian keeps its factor (PETSc factorised exactly the Jacobians assembled)
    assert rec["policy"] == "reuse-while-contracting" and reuse["solver"]["line_search"] == "basic"
    assert rec["assembled"] + rec["reused"] == reuse["info"]["newton"]
    assert rec["assembled"] <= reuse["info"]["newton"] // 3, rec
    assert reuse["factorisations"] == rec["assembled"]
    assert reuse["info"]["steps"] == full["info"]["steps"] == 2       # no step was cut
    # and it refactorises when Newton stalls: 14 Newton iterations against full Newton's 9
    # (measured; keeping the first Jacobian for good takes 28)
    assert reuse["info"]["newton"] <= 2 * full["info"]["newton"], (reuse["info"]["newton"], full["info"]["newton"])
    # the same answer to Newton's tolerance (|F| ≤ 1e-10): measured 7e-13 of the largest
    # value (1 rank; each run partitions the mesh anew on 2: the edges are compared there)
    if reuse["size"] == 1:
        scale = np.abs(full["X"]).max()
        assert np.abs(reuse["X"] - full["X"]).max() <= 1e-10 * scale
    assert np.abs(reuse["edges"] - full["edges"]).max() <= 1e-10 * np.abs(full["edges"]).max()


def test_jacobian_reuse_keeps_the_answer_of_full_newton():
    """[6, 2, 2], 2 steps: the default (Jacobian reuse while Newton contracts) against full
    Newton: same answer to Newton's tolerance, a third of the factorisations or fewer."""
    _check_reuse_keeps_the_answer()


@pytest.mark.mpi
def test_jacobian_reuse_keeps_the_answer_of_full_newton_on_two_ranks():
    """The same on 2 ranks (MUMPS in parallel): every rank takes the same decisions."""
    _check_reuse_keeps_the_answer()


# -- 1, 2 and 3 ranks ------------------------------------------------------------------------
def _worker(out):
    """Run the small membrane and slab iteratively; rank 0 writes the edges and the profile."""
    from mpi4py import MPI
    os.environ["CELLMIG_DIRECT_MAX_DOFS"] = "0"
    res = {}
    for name, (scene, sets) in (("membrane", MEMBRANE), ("slab", SLAB)):
        sim = _sim(scene, sets, comm=MPI.COMM_WORLD)
        sim.run()
        s = sim.summary()
        prof = sim.profile() if hasattr(sim, "profile") else None
        res[name] = {k: float(s[k]) for k in ("x_min", "x_max", "disp_left", "disp_right") if k in s}
        res[name]["pc"] = sim.solver_info["pc_type"]
        if prof is not None:
            res[name]["profile"] = np.asarray(prof).tolist()
        sim.destroy()
    if MPI.COMM_WORLD.rank == 0:
        with open(out, "w") as f:
            json.dump(res, f)


def test_one_two_three_ranks_agree(tmp_path):
    env = dict(ENV, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("CELLMIG_DIRECT_MAX_DOFS", None)
    res = {}
    for n in (1, 2, 3):
        out = tmp_path / f"r{n}.json"
        cmd = ["mpiexec", "-n", str(n), sys.executable, "-m", "mpi4py", os.path.abspath(__file__),
               "--worker", str(out)]
        with whole_machine(n):
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env, cwd=ROOT)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        res[n] = json.loads(out.read_text())
    for name in ("membrane", "slab"):
        ref = res[1][name]
        assert ref["pc"] == {"membrane": "fieldsplit", "slab": "python"}[name]
        for n in (2, 3):
            got = res[n][name]
            assert got["pc"] == ref["pc"], (name, n)
            for k in ("x_min", "x_max", "disp_left", "disp_right"):
                assert abs(got[k] - ref[k]) <= 1e-8 * max(abs(ref[k]), 1.0), (name, n, k, got[k], ref[k])


if __name__ == "__main__" and sys.argv[1:2] == ["--worker"]:
    _worker(sys.argv[2])


def test_fieldsplit_splits_by_field_name():
    """-pc_type fieldsplit with per-field options by the section's field names (c, v)."""
    prob, ex = mms.build(MPI.COMM_WORLD, 2, 8, 1, transient=True)
    X = mms.initial_vector(prob, 0.0, ex)
    opts = {"ksp_type": "gmres", "ksp_rtol": 1e-12, "pc_type": "fieldsplit", "pc_fieldsplit_type": "multiplicative",
            "fieldsplit_c_ksp_type": "preonly", "fieldsplit_c_pc_type": "lu",
            "fieldsplit_v_ksp_type": "preonly", "fieldsplit_v_pc_type": "lu"}
    ts = TimeIntegrator(prob, TimeSettings(t_end=0.1, dt=0.05, options=opts))
    ts.run(X)
    pc = ts.ts.getSNES().getKSP().getPC()
    assert pc.getType() == "fieldsplit"
    prefixes = [k.getOptionsPrefix() for k in pc.getFieldSplitSubKSP()]
    assert any(p.endswith("fieldsplit_c_") for p in prefixes) and any(p.endswith("fieldsplit_v_") for p in prefixes)
    e = mms.l2_errors(prob, prob.local_solution(X, 0.1), 0.1, ex)
    assert max(e) < 5e-3
