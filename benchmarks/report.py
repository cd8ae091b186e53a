"""The accuracy member's sections of docs/accuracy-vs-speed.md (benchmarks/run.py), from its result."""
from __future__ import annotations


def _f(x, fmt="{:.3g}"):
    return "—" if x is None else fmt.format(x)


def markdown(res: dict, figdir: str) -> str:
    L = []
    L += ["## Work–precision", "",
          "Error = the largest relative error of the two edge displacements, sampled every hour of the 8 h "
          "scene, against a fine reference (P2, BDF2) whose own error is estimated by Richardson "
          "extrapolation against the next coarser reference. BDF2 runs are stepped by cellmig's "
          "`BDFStepper` (cellmig/core/bdf.py), a transcription of PETSc's TSBDF + TSAdapt basic whose "
          "history can be checkpointed: it takes TSBDF's steps (tests/test_core_bdf.py).", "",
          f"![work-precision]({figdir}/workprecision.png)", ""]
    import workprecision
    for wp in res["workprecision"]:
        L += workprecision.markdown_scene(wp)
    sk = res["peer_skfem"]
    L += ["## Peers in the same run", "", "The strip's peers (numpy P1 + backward Euler, FD + solve_ivp) are in the "
          "homogeneous strip's section above, at their best over grids.", "", f"2D: scikit-fem assembling the same membrane residual and Jacobian (neo-Hookean plane "
          f"stress + friction, hand-written forms) on the same {sk['ours']['dofs']}-unknown mesh: scikit-fem "
          f"{sk['skfem']['residual_s'] + sk['skfem']['jacobian_s']:.3f} s, cellmig "
          f"{sk['ours']['residual_s'] + sk['ours']['jacobian_s']:.3f} s per residual + Jacobian: "
          f"**{sk['ratio']:.1f}×** in cellmig's favour.", ""]
    L += ["## Cost against size", "", f"![scaling]({figdir}/scaling.png)", "",
          "| scene | unknowns | ranks | s per step |", "|---|---|---|---|"]
    for r in res["scaling"]["rows"]:
        if "per_step" in r:
            L.append(f"| {r['scene']} | {r['dofs']} | {r['ranks']} | {r['per_step']:.4f} |")
    L.append("")
    for k, v in res["scaling"]["summary"].items():
        if "slope" in v:
            L.append(f"- {k}: log–log slope {v['slope']:.2f}")
        else:
            L.append(f"- {k}: " + ", ".join(f"{c}: {e:.2f}" for c, e in v.items()))
    L += ["", "Tiny 1D problems are faster on one rank (MUMPS and the halo exchange cost more than the "
          "work); 2D and 3D problems gain from the second rank.", ""]
    L += ["## No more than a scene needs", "", f"![chain]({figdir}/chain.png)", "",
          "| model | unknowns | wall s | right edge displacement μm |", "|---|---|---|---|"]
    for r in res["chain"]:
        L.append(f"| {r['scene']} | {r['dofs']} | {r['wall']:.2f} | {r['disp_right']:.3f} |")
    f = res["failures"]
    cn = f["crank_nicolson"]
    ex = f["explicit_diffusion"]
    L += ["", "The strip answers the strip's question at a fraction of the membrane's and the slab's cost; the "
          "slab is for what only 3D has (shear through the thickness, basal loading).", "",
          "## Where methods fail", "",
          "**Crank–Nicolson with the jump of p at t = 0.** Total variation of p beyond a monotone profile after "
          "each 300 s step (0 = no oscillation): CN " + ", ".join(f"{x:.2f}" for x in cn["cn"]["tv_excess_per_step"])
          + "; backward Euler " + ", ".join(f"{x:.1e}" for x in cn["beuler"]["tv_excess_per_step"])
          + ". θ = ½ is A-stable but not L-stable: the stiff high-frequency modes of the jump are multiplied by "
          "≈ −1 each step instead of damped. cellmig warns when θ < 1 is chosen.", "",
          f"**An explicit scheme beyond its step.** Forward Euler on the p-equation (lumped P1 mass), "
          f"h²/(2κ) = {ex['limit_dt']:.1f} s: at 0.9× the limit max|p| = {ex['dt=0.9x']['max_abs_p']:.3g} after 1 h; "
          f"at 1.1× it is {ex['dt=1.1x']['max_abs_p']:.3g}. cellmig offers only implicit schemes for this reason.", "",
          "**Newton without a line search at large steps** (hypothesis (ii) scene, 8 h, Newton iterations and "
          "rejected steps; a rejected step is cut by ¼ and retried):", "",
          "| μ | dt | line search | ok | steps | Newton its | rejected | right edge μm |", "|---|---|---|---|---|---|---|---|"]
    for r in f["newton_line_search"]:
        L.append(f"| {r['mu']} | {r['dt']} | {r['line_search']} | {r['ok']} | {r.get('steps', '—')} | "
                 f"{r.get('newton', '—')} | {r.get('rejected', '—')} | {_f(r.get('disp_right'), '{:.1f}')} |")
    mp = f["mixed_pairs"]
    L += ["", "At the paper's parameters plain Newton converges even with one 8 h step, in fewer iterations "
          "than with the backtracking line search; only at extreme softness (μ = 0.05 kPa, stretches ≈ 15) do "
          "steps fail, and the cut-back recovers them — the two runs then take different step sequences, and "
          "their very different answers say that an 8 h step is far outside any accuracy at such strains, not "
          "that either solver is wrong. Inverted elements (det F ≤ 0) are reported to SNES as "
          "a domain error (NaN residual), so Newton never converges to a mirrored, inside-out solution.", "",
          "**P1–P1 against P2–P1 for the incompressible slab.** Discrete inf–sup constants on three meshes: "
          "P2–P1 " + ", ".join(f"{b:.3f}" for b, _ in mp["inf_sup"]["P2-P1"]) + " (one zero mode: the constant); "
          "P1–P1 " + ", ".join(f"{b:.1e} ({z} zero modes)" for b, z in mp["inf_sup"]["P1-P1"])
          + f". In the slab scene the pressure's largest second difference between neighbouring nodes is "
          f"{mp['P2-P1']['pressure_second_difference_max']:.2e} kPa with P2–P1 and "
          f"{mp['P1-P1']['pressure_second_difference_max']:.2e} kPa with P1–P1. cellmig warns when P1–P1 is chosen.", ""]
    ra = f["runaway"]
    L += ["**Hypothesis (ii) on an unbounded gradient.** Speed of the centre of the extent, μm/h, hour by hour: "
          "linear " + ", ".join(f"{v:.1f}" for v in ra["linear"]["centre_speed_um_per_h"])
          + "; clipped to [2, 40] kPa " + ", ".join(f"{v:.1f}" for v in ra["clipped"]["centre_speed_um_per_h"])
          + ". On the linear gradient the stiff edge keeps meeting stiffer substrate and the propulsion keeps "
          "growing; a gel with ends saturates. cellmig warns when E_s ≤ 0 appears under the monolayer.", "",
          "**A mesh too coarse for the boundary layer √(κt).** Edge error over the first hour (dt = 5 s):", "",
          "| cells | h μm | √(κ·10 min) μm | edge error | warned at start |", "|---|---|---|---|---|"]
    for r in f["coarse_boundary_layer"]:
        L.append(f"| {r['cells']} | {r['h_um']:.1f} | {r['layer_10min_um']:.1f} | {r['edge_error']:.2e} | {r['warned']} |")
    L.append("")
    return "\n".join(L)

