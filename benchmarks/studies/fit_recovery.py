"""cellmig fit: recovery of known parameters over noise seeds, and the cost of a fit.

For each case (γ alone, ξ alone, γ ξ κ together) synthetic data are made from known
parameters plus seeded Gaussian noise of known standard deviation, and fitted from a start
away from the truth. Over the seeds: the fraction within 2 reported standard errors (≈ 95 %
expected), and the spread (sample standard deviation) of the fitted values against the mean
reported standard error (they should agree within 30 %). Then the cost of a one-parameter
fit at the paper's resolution (250 cells, 8 h, dt = 60 s) in model-run equivalents: the fit's
wall time over a plain run's (no sensitivities), measured back to back in one process.

    python benchmarks/studies/fit_recovery.py            # 20 seeds, the paper-resolution cost (~5 min)
    python benchmarks/studies/fit_recovery.py --quick    # 3 seeds, a coarse cost (~20 s): the test runs it
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

from cellmig.config import load_config  # noqa: E402
from cellmig.fit import data  # noqa: E402
from cellmig.fit.fitting import fit  # noqa: E402
from cellmig.fit.parameters import parse_free, with_values  # noqa: E402
from cellmig.fit.sensitivity import run_with_sensitivities  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
COARSE = ["domain.cells=20", "time.end=2 h", "time.dt=300 s"]
CASES = {
    "gamma": dict(config="configs/gradient_i.yaml", start=["model.flow_rule.gamma=2e-5 um/(kPa*s)"],
                  keys=["model.flow_rule.gamma"], truth=[1e-5], cols=["x_min", "x_max"], sd=[0.2, 0.2]),
    "xi": dict(config="configs/gradient_ii.yaml", start=["model.traction.xi=4 Pa"], keys=["model.traction.xi"],
               truth=[0.008], cols=["x_min", "x_max", "sigma_xx_max"], sd=[0.2, 0.2, 0.01]),
    "gamma_xi_kappa": dict(config="configs/gradient_i.yaml",
                           start=["model.flow_rule.gamma=1.5e-5 um/(kPa*s)", "model.traction.xi=6 Pa",
                                  "model.flow_rule.kappa=0.4 um^2/s"],
                           keys=["model.flow_rule.gamma", "model.traction.xi", "model.flow_rule.kappa"],
                           truth=[1e-5, 0.008, 0.3], cols=["x_min", "x_max", "x_centroid", "sigma_xx_max"],
                           sd=[0.1, 0.1, 0.05, 0.005]),
}


def one_fit(cfg, case, times, seed, tmp):
    clean = run_with_sensitivities(with_values(cfg, case["keys"], case["truth"]), [], [], times, case["cols"])[0]
    sd = np.broadcast_to(np.asarray(case["sd"]), clean.shape)
    noisy = clean + sd * np.random.default_rng(seed).standard_normal(clean.shape)
    path = os.path.join(tmp, f"data_{seed}.csv")
    data.write(path, times, case["cols"], noisy, sd, time_unit="h")
    obs = data.read(path, cfg["time"]["end"])
    t0 = time.perf_counter()
    rec = fit(cfg, [parse_free(cfg, k) for k in case["keys"]], obs)
    wall = time.perf_counter() - t0
    return rec, wall, obs


def recovery(name, case, seeds, tmp, first=0):
    cfg = load_config(os.path.join(ROOT, case["config"]), COARSE + case["start"])[0]
    times = np.arange(1, 9) * 900.0
    vals, ses, inside, runs, chi2 = [], [], [], [], []
    for seed in range(first, first + seeds):
        rec, _, _ = one_fit(cfg, case, times, seed, tmp)
        v = [rec["parameters"][k]["value"] for k in case["keys"]]
        s = [rec["parameters"][k]["stderr"] for k in case["keys"]]
        vals.append(v)
        ses.append(s)
        inside.append([abs(a - t) <= 2 * b for a, b, t in zip(v, s, case["truth"])])
        runs.append(rec["model_runs"])
        chi2.append(rec["chi2"])
    vals, ses = np.array(vals), np.array(ses)
    out = {"seeds": seeds, "first_seed": first, "dof": rec["dof"], "mean_chi2": float(np.mean(chi2)), "model_runs": runs, "parameters": {}}
    for j, k in enumerate(case["keys"]):
        spread = float(vals[:, j].std(ddof=1)) if seeds > 1 else float("nan")
        mse = float(ses[:, j].mean())
        out["parameters"][k] = {"truth": case["truth"][j], "mean": float(vals[:, j].mean()), "spread": spread,
                                "mean_stderr": mse, "stderr_over_spread": mse / spread if spread else None,
                                "within_2se": int(np.sum([row[j] for row in inside]))}
    print(f"{name}: " + "; ".join(f"{k.split('.')[-1]}: mean {p['mean']:.5g} (truth {p['truth']:g}), spread "
                                  f"{p['spread']:.3g}, mean stderr {p['mean_stderr']:.3g}, ratio "
                                  f"{(p['stderr_over_spread'] or float('nan')):.3f}, within 2 se "
                                  f"{p['within_2se']}/{seeds}" for k, p in out["parameters"].items())
          + f"; runs {min(runs)}-{max(runs)}; mean chi2 {out['mean_chi2']:.3g} (dof {out['dof']})", flush=True)
    return out


def cost(quick, tmp):
    """One-parameter fit (γ) in model-run equivalents."""
    case = CASES["gamma"]
    sets = COARSE if quick else ["domain.cells=250", "time.end=8 h", "time.dt=60 s"]
    cfg = load_config(os.path.join(ROOT, case["config"]), sets + case["start"])[0]
    times = np.arange(1, 17) * 1800.0 if not quick else np.arange(1, 9) * 900.0
    rec, wall, obs = one_fit(cfg, case, times, 0, tmp)
    t0 = time.perf_counter()
    run_with_sensitivities(with_values(cfg, case["keys"], [rec["parameters"][case["keys"][0]]["value"]]), [], [],
                           obs.times, obs.columns)
    plain = time.perf_counter() - t0
    out = {"resolution": sets, "fit_seconds": wall, "plain_run_seconds": plain, "run_equivalents": wall / plain,
           "model_runs": rec["model_runs"], "sensitivity_solves": rec["sensitivity_solves"],
           "gamma": rec["parameters"][case["keys"][0]]}
    print(f"cost of a one-parameter fit ({' '.join(sets)}): {wall:.2f} s = {wall / plain:.2f} run-equivalents "
          f"(plain run {plain:.2f} s), {rec['model_runs']} model runs, {rec['sensitivity_solves']} sensitivity "
          "solves", flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None)
    ap.add_argument("--seeds", type=int, default=None, help="noise seeds per case (default 20; --quick 3)")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    ap.add_argument("--no-cost", action="store_true", help="skip the cost measurement")
    a = ap.parse_args(argv)
    import tempfile
    seeds = a.seeds or (3 if a.quick else 20)
    res = {"quick": a.quick}
    with tempfile.TemporaryDirectory() as tmp:
        res["recovery"] = {n: recovery(n, CASES[n], seeds, tmp, a.first_seed) for n in a.cases}
        if not a.no_cost:
            res["cost"] = cost(a.quick, tmp)
    out = a.out or os.path.join(ROOT, "benchmarks", "results", "fit_recovery_quick.json" if a.quick
                                else "fit_recovery.json")
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    from common import write_result
    write_result(out, res)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
