"""`cellmig fit CONFIG --data FILE --free KEY [--free KEY2 ...] [-o DIR]` (see docs/fitting.md)."""
from __future__ import annotations

import os

EXIT_CONFIG = 2


def cmd_fit(a) -> int:
    from mpi4py import MPI

    from cellmig.cli import _load, say
    from . import data as data_mod
    from .fitting import cost_in_runs, figure, fit, write_json
    from .parameters import FreeParameterError, parse_free, with_values
    from .sensitivity import NotDifferentiable, check_differentiable
    comm = MPI.COMM_WORLD
    cfg, _ = _load(a.config, a.set)
    try:
        check_differentiable(cfg)
        free = [parse_free(cfg, f) for f in a.free]
        keys = [p.key for p in free]
        if len(set(keys)) != len(keys):
            raise FreeParameterError("--free: a parameter is given twice")
        obs = data_mod.read(a.data, float(cfg["time"]["end"]))
    except (NotDifferentiable, FreeParameterError, data_mod.DataError) as exc:
        say(f"error: {exc}", err=True)
        return EXIT_CONFIG
    out = a.output or os.path.join("runs", os.path.splitext(os.path.basename(a.config))[0] + "-fit")
    if comm.Get_rank() == 0:
        os.makedirs(out, exist_ok=True)
    comm.Barrier()
    what = ", ".join(obs.columns) + (f"sigma_xx at {len(obs.profile_x)} positions" if len(obs.profile_x) else "")
    say(f"cellmig fit {cfg['name']!r}: {', '.join(keys)} to {obs.count} values of {what} in {a.data} -> {out}")
    jobs = a.jobs if a.jobs else 1
    if jobs == 0:
        from cellmig.ensemble import usable_cores
        jobs = usable_cores()
    from cellmig import ensemble
    if ensemble.executor_kind(jobs) == "processes" and comm.Get_size() > 1:
        say(f"error: -j {jobs} under mpiexec with {comm.Get_size()} ranks: use `mpiexec -n K python -m "
            "mpi4py.futures -m cellmig fit ...` to spread a fit's independent runs over ranks", err=True)
        return EXIT_CONFIG
    from cellmig.sweep import _petsc_tokens
    petsc = _petsc_tokens()
    if a.starts > 1:
        from .independent import multi_start
        say(f"  {a.starts} starts, on {ensemble.executor_kind(jobs)}")
        record, table = multi_start(cfg, free, obs, a.starts, jobs, a.max_runs, petsc)
        record["starts"] = table
        for row in table:
            say("  start " + ", ".join(f"{k.split('.')[-1]} = {v:.4g}" for k, v in row["start"].items()) + ": "
                + (f"chi2 = {row['chi2']:.6g} ({row['runs']} runs)" if "chi2" in row else f"failed: {row['error']}"))
    else:
        from .fitting import FitFailure
        try:
            record = fit(cfg, free, obs, comm=comm, log=say, max_evaluations=a.max_runs)
        except FitFailure as exc:
            say(f"error: {exc}", err=True)
            return 1
    if a.check_gradient:
        from .independent import gradient_check
        theta = [record["parameters"][k]["value"] for k in keys]
        record["gradient_check"] = gc = gradient_check(cfg, free, obs, theta, jobs, comm, petsc)
        if gc.get("ok"):
            say(f"  gradient check at the fit: sensitivities vs central differences of whole runs, largest relative "
                f"difference {gc['largest']:.2e} ({gc['runs']} runs)")
        else:
            say(f"warning: the gradient check failed: {gc.get('error')}", err=True)
    plain = cost_in_runs(cfg, record, obs, comm)
    record["plain_run_seconds"] = plain
    record["cost_run_equivalents"] = record["seconds"] / plain if plain > 0 else None
    record["data"] = os.path.abspath(a.data)
    record["config"] = os.path.abspath(a.config)
    best = with_values(cfg, keys, [record["parameters"][k]["value"] for k in keys])
    from cellmig.cli import _execute
    run_dir = os.path.join(out, "best_run")
    code = _execute(best, run_dir, True, argv=["cellmig", "run", "(fit best point)", "-o", run_dir])
    record["best_run"] = os.path.abspath(run_dir)
    record["status"] = ("converged" if record["optimiser"]["success"] else "not converged") + \
        ("" if code == 0 else f"; the best run failed (exit {code})")
    if comm.Get_rank() == 0:
        write_json(os.path.join(out, "fit.json"), record)
        hist = os.path.join(run_dir, "history.csv")
        if code == 0 and os.path.exists(hist):
            figure(os.path.join(out, "fit.png"), obs, hist, record)
    for key, v in record["parameters"].items():
        say(f"  {key} = {v['value']:.6g} +- {v['stderr']:.3g} {v['unit'] or ''}")
    say(f"  chi2 = {record['chi2']:.6g} for {record['dof']} degrees of freedom; {record['model_runs']} model runs, "
        f"{record['sensitivity_solves']} sensitivity solves, {record['cost_run_equivalents']:.3g} run-equivalents; "
        f"{record['status']}")
    for w in record["warnings"]:
        say(f"warning: {w}", err=True)
    return 0 if code == 0 else code


def add_parser(sub):
    f = sub.add_parser("fit", help="fit model parameters to data (weighted least squares, exact gradients)")
    f.add_argument("config")
    f.add_argument("--data", required=True, help="CSV with t and history.csv columns (units in the header: `t [h]`)")
    f.add_argument("--free", action="append", required=True, metavar="KEY[=LO..HI]",
                   help="a parameter to fit, e.g. model.flow_rule.gamma or model.traction.xi=\"1 Pa..20 Pa\"")
    f.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    f.add_argument("--allow-plugin", action="append", default=[], metavar="MODULE",
                   help="let the config's plugins: import MODULE (not an installed cellmig plugin package)")
    f.add_argument("-o", "--output", help="fit folder (default runs/<config>-fit)")
    f.add_argument("--max-runs", type=int, default=40, help="at most this many model runs (default 40; per start)")
    f.add_argument("--starts", type=int, default=1, metavar="K",
                   help="fit from K starting points (the given start and K-1 spread over the bounds), keep the best")
    f.add_argument("--check-gradient", action="store_true",
                   help="compare the sensitivities at the fit with central differences of whole runs (2 runs per parameter)")
    f.add_argument("-j", "--jobs", type=int, default=None, metavar="N",
                   help="run the independent evaluations (starts, gradient check) on N local processes (0: one per core)")
    f.set_defaults(fn=cmd_fit)
    return f
