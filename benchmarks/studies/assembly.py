"""Assembly throughput: our nonlinear residual + Jacobian against scikit-fem's linear
elasticity matrix, on the same 2D P1 vector mesh, in the same run.

    python benchmarks/studies/assembly.py [--n 320] [--repeat 5] [--quick]
    mpiexec -n 2 python benchmarks/studies/assembly.py ...      (the 2-rank row; skfem runs on 1)

Ours: the neo-Hookean membrane momentum term plus friction (a nonlinear vector problem),
residual F(U, U̇) = gather + terms + bincount + localToGlobal, Jacobian = terms + element
matrices + setValuesCOO + assemble. Theirs: `asm(linear_elasticity, ib)` (values and the
scipy COO → CSR conversion). Timed by the suite's rule (common.timed: medians of `repeat`
runs after one warm-up, under the CPU lock on rank 0; ours is common.membrane_assembly, the
suite's own, on its 500 µm square: the random state stays admissible there, and a side does
not change an assembly's cost); dofs/s = global dofs / time.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np
from mpi4py import MPI

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from common import membrane_assembly, timed, write_result  # noqa: E402


def skfem_elasticity(n, repeat):
    import skfem
    from skfem.models.elasticity import lame_parameters, linear_elasticity
    m = skfem.MeshTri.init_tensor(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    ib = skfem.Basis(m, skfem.ElementVector(skfem.ElementTriP1()), intorder=2)
    form = linear_elasticity(*lame_parameters(1.0, 0.3))
    matrix_s, _, K = timed(lambda: skfem.asm(form, ib), repeat, warmup=1)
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
    me = membrane_assembly(n, a.repeat, length=500.0)   # the suite's square (µm): the state stays admissible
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
