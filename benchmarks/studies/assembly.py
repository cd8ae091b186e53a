"""Assembly throughput: our nonlinear residual + Jacobian against scikit-fem's linear
elasticity matrix, on the same 2D P1 vector mesh, in the same run.

    python benchmarks/studies/assembly.py [--n 320] [--repeat 5] [--quick]
    mpiexec -n 2 python benchmarks/studies/assembly.py ...      (the 2-rank row; skfem runs on 1)

Ours: the neo-Hookean membrane momentum term plus friction (a nonlinear vector problem),
residual F(U, U̇) = gather + terms + bincount + localToGlobal, Jacobian = terms + element
matrices + setValuesCOO + assemble. Theirs: `asm(linear_elasticity, ib)` (values and the
scipy COO → CSR conversion). Medians of `repeat` timings; dofs/s = global dofs / time.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
from mpi4py import MPI

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from common import timed, write_result  # noqa: E402


def ours(n, repeat, comm=None, length=1.0):
    """Median residual and Jacobian times of the membrane momentum + friction on an n×n mesh."""
    from cellmig.core import mesh as meshes
    from cellmig.core.fields import Field, FieldLayout
    from cellmig.core.problem import Problem
    from cellmig.materials.neohookean import NeoHookean
    from cellmig.physics.reductions import Membrane
    from cellmig.physics.terms import Friction, Momentum
    comm = comm or MPI.COMM_WORLD
    t0 = time.perf_counter()
    mesh = meshes.rectangle(comm, n, n, (0, 0), (length, length), diagonal="right")
    lay = FieldLayout(mesh, [Field("u", 2, 1)])
    red = Membrane()
    prob = Problem(lay, [Momentum(red, NeoHookean(2.5), 6.0), Friction(red, 1.0)], quadrature_degree=2)
    setup = time.perf_counter() - t0
    X = prob.create_global()
    rng = np.random.default_rng(comm.rank)
    X.setArray(0.01 * rng.standard_normal(X.getLocalSize()))
    Xd = X.duplicate()
    Xd.setArray(0.01 * rng.standard_normal(X.getLocalSize()))
    F = X.duplicate()

    def together(fn):                # every rank starts and ends a run at once
        return lambda: (comm.Barrier(), fn(), comm.Barrier())

    res_s = timed(together(lambda: prob.assemble_residual(0.0, X, Xd, F)), repeat, lock=False)[0]
    jac_s = timed(together(lambda: prob.assemble_jacobian(0.0, X, Xd, 10.0, prob.J)), repeat, lock=False)[0]
    return {"dofs": int(lay.nglobal), "cells": int(mesh.global_num_cells()), "setup_s": setup,
            "residual_s": res_s, "jacobian_s": jac_s}


def skfem_elasticity(n, repeat):
    import skfem
    from skfem.models.elasticity import lame_parameters, linear_elasticity
    m = skfem.MeshTri.init_tensor(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    ib = skfem.Basis(m, skfem.ElementVector(skfem.ElementTriP1()), intorder=2)
    form = linear_elasticity(*lame_parameters(1.0, 0.3))
    matrix_s, _, K = timed(lambda: skfem.asm(form, ib), repeat)
    return {"dofs": int(ib.N), "cells": int(m.t.shape[1]), "matrix_s": matrix_s, "nnz": int(K.nnz)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=320)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="a small mesh, to keep the script from rotting")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "results", "assembly.json"))
    a = ap.parse_args()
    n = 40 if a.quick else a.n
    comm = MPI.COMM_WORLD
    size = comm.Get_size()
    me = ours(n, a.repeat)
    peer = skfem_elasticity(n, a.repeat) if comm.rank == 0 else None
    if comm.rank != 0:
        return
    dofs = me["dofs"]
    ours_total = me["residual_s"] + me["jacobian_s"]
    row = {"ranks": size, "n": n, **me, "ours_residual_plus_jacobian_s": ours_total,
           "ours_dofs_per_s": dofs / ours_total, "skfem": peer,
           "skfem_dofs_per_s": peer["dofs"] / peer["matrix_s"],
           "ratio_ours_vs_skfem": peer["matrix_s"] / ours_total}
    print(f"{'ranks':>5} {'dofs':>8} {'residual s':>11} {'jacobian s':>11} {'ours dofs/s':>12} "
          f"{'skfem K s':>10} {'skfem dofs/s':>13} {'ours/skfem':>10}")
    print(f"{size:>5} {dofs:>8} {me['residual_s']:>11.4f} {me['jacobian_s']:>11.4f} {row['ours_dofs_per_s']:>12.3g} "
          f"{peer['matrix_s']:>10.4f} {row['skfem_dofs_per_s']:>13.3g} {row['ratio_ours_vs_skfem']:>10.2f}")
    if MPI.COMM_WORLD.rank == 0:
        write_result(a.out, row, f"{'quick' if a.quick else 'full'}_{size}rank")


if __name__ == "__main__":
    main()
