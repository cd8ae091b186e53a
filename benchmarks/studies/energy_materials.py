"""Cost of a material written as an energy (tensortrax AD) against the hand-written law.

    python benchmarks/studies/energy_materials.py [--cells 40 4 4] [--repeat 5] [--quick]

On the 3D slab (configs/slab_strip.yaml: solid, Taylor–Hood P2–P1, mixed u–Π), at a
perturbed state (random displacement, a step of 10 min, random committed Maxwell metric),
for each pair — cellmig's neo_hookean against neo_hookean_psi, cellmig-lab's
maxwell_neo_hookean against maxwell_psi (cellmig_lab/psi_twins.py) — it times

    material   law.evaluate(F, tangent=True, internal, dt) on every quadrature point of the
               momentum term (what one Jacobian asks of the law)
    jacobian   the full Jacobian assembly (all terms, element matrices, setValuesCOO, assemble)
    residual   the full residual assembly

and checks that the pair gives the same P and A (max relative difference). Medians of
`repeat` timings; the table is printed and written to benchmarks/results/energy_materials.json.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # benchmarks/ (studies/ is inside it)
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

from common import timed, write_result  # noqa: E402

PAIRS = (("neo_hookean", "neo_hookean_psi"), ("maxwell_neo_hookean", "maxwell_psi"))


def measure(material: str, cells, repeat: int, seed: int = 0, dt: float = 600.0):
    """Timings of one law on the slab, and its (P, A) at the momentum points."""
    from mpi4py import MPI

    from cellmig.config import load_config
    from cellmig.model.mechanics import momentum_term
    from cellmig.model.simulation import Simulation
    cfg, _ = load_config(os.path.join(os.path.dirname(HERE), "configs", "slab_strip.yaml"),
                         [f"domain.cells=[{','.join(str(c) for c in cells)}]", f"model.material.type={material}",
                          "output.fields=false", "output.figures=false"])
    sim = Simulation(cfg, None, MPI.COMM_SELF)
    prob = sim.problem
    a = prob.assembler
    rng = np.random.default_rng(seed)
    X = prob.create_global()
    X.setArray(0.05 * rng.standard_normal(X.getLocalSize()))     # |∇u| ~ 0.1 on 12.5 um cells
    Xd = X.duplicate()
    Xd.setArray(0.01 * rng.standard_normal(X.getLocalSize()))
    a.dt = dt
    for k in list(a.internal):
        h = 0.05 * rng.standard_normal(a.internal[k].shape)
        a.internal[k] = 0.5 * (h + np.swapaxes(h, -1, -2))
    term = momentum_term(sim)
    U = prob.local_solution(X, 0.0)
    s = a.state(0.0, U, None, a.rule_of(term))
    F = (s.grads["u"] + np.eye(3)).reshape(-1, 3, 3)
    hist = {k: a.internal[k] for k in term.internal_variables}
    law = sim.parts.material
    t_mat = timed(lambda: law.evaluate(F, True, hist, dt), repeat, warmup=1)[0]
    res = law.evaluate(F, True, hist, dt)
    R = X.duplicate()
    t_res = timed(lambda: prob.assemble_residual(0.0, X, Xd, R), repeat, warmup=1)[0]
    t_jac = timed(lambda: prob.assemble_jacobian(0.0, X, Xd, 10.0, prob.J), repeat, warmup=1)[0]
    out = {"material": material, "points": int(F.shape[0]), "dofs": int(sim.layout.nglobal),
           "material_s": t_mat, "jacobian_s": t_jac, "residual_s": t_res}
    sim.destroy()
    return out, np.asarray(res.P), np.broadcast_to(res.A, (F.shape[0], 3, 3, 3, 3))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--cells", type=int, nargs=3, default=[40, 4, 4])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="[8, 1, 1] cells, 2 repeats: keeps the script from rotting")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "energy_materials.json"))
    a = ap.parse_args(argv)
    cells, repeat = ([8, 1, 1], 2) if a.quick else (a.cells, a.repeat)
    import cellmig_lab.psi_twins  # noqa: F401  (registers neo_hookean_psi, maxwell_psi)
    rows = []
    for hand, psi in PAIRS:
        rh, Ph, Ah = measure(hand, cells, repeat)
        rp, Pp, Ap = measure(psi, cells, repeat)
        rows.append({"hand": rh, "psi": rp,
                     "P_rel_diff": float(np.abs(Pp - Ph).max() / np.abs(Ph).max()),
                     "A_rel_diff": float(np.abs(Ap - Ah).max() / np.abs(Ah).max()),
                     "material_ratio": rp["material_s"] / rh["material_s"],
                     "jacobian_ratio": rp["jacobian_s"] / rh["jacobian_s"],
                     "residual_ratio": rp["residual_s"] / rh["residual_s"]})
    print(f"slab {cells[0]}x{cells[1]}x{cells[2]} (P2-P1), {rows[0]['hand']['points']} momentum points, "
          f"{rows[0]['hand']['dofs']} dofs; medians of {repeat}")
    print(f"{'law':>22} {'material s':>11} {'jacobian s':>11} {'residual s':>11} {'|dP|/|P|':>9} {'|dA|/|A|':>9}")
    for r in rows:
        for side in ("hand", "psi"):
            m = r[side]
            diff = (f"{r['P_rel_diff']:>9.1e} {r['A_rel_diff']:>9.1e}" if side == "psi" else "")
            print(f"{m['material']:>22} {m['material_s']:>11.4f} {m['jacobian_s']:>11.4f} {m['residual_s']:>11.4f} {diff}")
        print(f"{'ratio psi/hand':>22} {r['material_ratio']:>11.2f} {r['jacobian_ratio']:>11.2f} {r['residual_ratio']:>11.2f}")
    result = {"cells": list(cells), "repeat": repeat, "rows": rows}
    write_result(a.out, result, "quick" if a.quick else "full")
    return result


if __name__ == "__main__":
    main()
