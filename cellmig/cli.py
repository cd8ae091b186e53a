"""The `cellmig` command: run, validate, schema, plugins, sweep, plot, restart, check, fit.

Config errors are found before any mesh or PETSc object exists and end with exit status 2
and one line `file:line: path: what was expected` (no traceback). Under mpiexec only rank
0 prints.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

from cellmig.app.messages import EXIT_CONFIG, config_error, rank as _rank, say  # noqa: F401
from cellmig.app.messages import load as _load


def cmd_validate(a):
    cfg, _, _ = _load(a.config, a.set)
    say(f"{a.config}: valid ({cfg['name']}; {cfg['domain']['type']}, {cfg['model']['reduction']['type']}, "
        f"end {cfg['time']['end']:g} s)")
    return 0


def cmd_schema(a):
    from cellmig.config import json_schema
    from cellmig.config import load_builtins
    load_builtins()
    say(json.dumps(json_schema(), indent=2, default=str))
    return 0


def cmd_plugins(a):
    from cellmig.config import load_builtins
    from cellmig.registries import ALL
    load_builtins()
    out = {}
    for kind, reg in ALL.items():
        out[kind] = reg.describe()
        if reg.errors:
            out[kind + "_failed"] = [{"type": k, "provider": reg.providers.get(k), "error": v} for k, v in reg.errors.items()]
    if a.json:
        say(json.dumps(out, indent=2, default=str))
        return 0
    lines = []
    for kind, reg in ALL.items():
        lines.append(f"{kind} (entry points: {reg.group})")
        for d in out[kind]:
            lines.append(f"  {d['type']:<22} [{d['source']}]  {d['doc']}")
            facts = {k: v for k, v in d.items() if k not in ("type", "source", "doc", "params")}
            if facts:      # what a kind declares besides parameters (a domain's dimension, regions)
                lines.append("      " + "; ".join(f"{k}: {', '.join(v) if isinstance(v, list) else v}"
                                                  for k, v in facts.items()))
            for p in d["params"]:
                bits = [f"default {p['default']!r}" if "default" in p else "required"]
                if p.get("unit"):
                    bits.insert(0, p["unit"])
                for k in ("minimum", "maximum", "choices"):
                    if k in p:
                        bits.append(f"{k} {p[k]}")
                lines.append(f"      {p['name']:<16} {'; '.join(bits)}  {p['doc']}")
        for f in out.get(kind + "_failed", []):
            lines.append(f"  {f['type']:<22} [FAILED to load from {f['provider']}]  {f['error']}")
    say("\n".join(lines))
    return 0


def _run_folder(cfg, config_path, out):
    if out:
        return out
    stem = os.path.splitext(os.path.basename(config_path))[0] if config_path else "default"
    return os.path.join("runs", stem)


def cmd_run(a):
    sets = list(a.set) + ([f"accuracy.target={a.accuracy}"] if a.accuracy is not None else [])
    cfg, _, given = _load(a.config, sets)
    from cellmig.app.runner import run_config
    return run_config(cfg, _run_folder(cfg, a.config, a.output), a.quiet, force=a.force,
                      config=os.path.realpath(a.config) if a.config else None, auto=not a.output, given=given)


def cmd_fit(a):
    from cellmig.app.fit import cmd_fit as fit
    return fit(a)


def cmd_restart(a):
    from cellmig.app.restart import restart
    return restart(a.run_dir, a.until, a.quiet)


def _is_sweep(d):
    return os.path.exists(os.path.join(d, "summary.csv")) and not os.path.exists(os.path.join(d, "history.csv"))


def cmd_plot(a):
    from cellmig.post.plotting import plot_compare, plot_run, run_labels, sweep_points
    for d in a.run_dir:
        if not os.path.isdir(d) or not (os.path.exists(os.path.join(d, "history.csv")) or _is_sweep(d)):
            say(f"error: {d}: not a run folder (no history.csv) nor a sweep folder (no summary.csv)", err=True)
            return EXIT_CONFIG
    if not a.compare:
        if len(a.run_dir) > 1 or _is_sweep(a.run_dir[0]):
            say("error: several folders or a sweep folder: use --compare to overlay them", err=True)
            return EXIT_CONFIG
        if _rank() == 0:
            for p in plot_run(a.run_dir[0]):
                say(p)
        return 0
    points = []
    for d in a.run_dir:
        if _is_sweep(d):
            points += sweep_points(d)
    runs = [d for d in a.run_dir if not _is_sweep(d)]
    points += list(zip(run_labels(runs), runs)) if runs else []
    out = a.output or (os.path.join(a.run_dir[0], "compare.png") if len(a.run_dir) == 1 else "compare.png")
    if _rank() == 0:
        plot_compare(points, out)
        say(out)
        for label, d in points:
            say(f"  {label}: {d}")
    return 0


def cmd_sweep(a):
    from cellmig.app.sweep import cmd_sweep as sweep
    return sweep(a)


def cmd_check(a):
    from cellmig.model.checking import check_type
    from cellmig.config import ConfigError, import_plugins
    from cellmig.config import load_builtins
    load_builtins()
    try:
        import_plugins(a.plugin, {}, "--plugin", trusted=True)    # the user's own request
    except ConfigError as exc:
        return config_error(exc)
    ok, report = check_type(a.type, dims=a.dim)
    say(report)
    return 0 if ok else 1


def _allow_plugin_argument(parser):
    parser.add_argument("--allow-plugin", action="append", default=[], metavar="MODULE",
                        help="let a config's plugins: import MODULE (and its submodules), which is not an installed "
                             "cellmig plugin package; importing a module runs its code (repeatable)")


def build_parser():
    p = argparse.ArgumentParser(prog="cellmig", description="Continuum models of collective cell migration on "
                                "substrates of varying stiffness (durotaxis).")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run a scene (no CONFIG: the paper's homogeneous strip)")
    r.add_argument("config", nargs="?", help="a YAML scene")
    r.add_argument("-o", "--output", help="run folder (default runs/<config name>)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set model.material.mu='5 kPa'")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress display")
    r.add_argument("--force", action="store_true",
                   help="write into a folder that holds a completed or interrupted run (its files are replaced) "
                        "or files cellmig did not write (they are left alone)")
    r.add_argument("--accuracy", metavar="TARGET",
                   help="requested relative error of what the run reports, e.g. 1e-4 (= --set accuracy.target=...): "
                        "cellmig chooses what the config leaves open and reports the error it estimates")
    _allow_plugin_argument(r)
    r.set_defaults(fn=cmd_run)

    v = sub.add_parser("validate", help="check a config without running it")
    v.add_argument("config")
    v.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    _allow_plugin_argument(v)
    v.set_defaults(fn=cmd_validate)

    s = sub.add_parser("schema", help="the JSON Schema of the config (plugins included)")
    s.set_defaults(fn=cmd_schema)

    pl = sub.add_parser("plugins", help="every registered type with its parameters and origin")
    pl.add_argument("--json", action="store_true")
    pl.set_defaults(fn=cmd_plugins)

    sw = sub.add_parser("sweep", help="run a scene over a grid of parameter values")
    sw.add_argument("config")
    sw.add_argument("--param", action="append", required=True, metavar="KEY=V1,V2,...")
    sw.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    sw.add_argument("-o", "--output", help="sweep folder (default runs/<config>-sweep, or the next free "
                                           "runs/<config>-sweep-2, ... if it holds another config file's sweep)")
    sw.add_argument("--force", action="store_true",
                    help="write the sweep into a folder that holds files cellmig did not write (they are left alone), "
                         "or another config file's sweep (its points of the same name are rerun where they differ)")
    sw.add_argument("-j", "--jobs", type=int, default=None, metavar="N",
                    help="run N points at once in local worker processes (0: one per core); under "
                         "`mpiexec -n K python -m mpi4py.futures -m cellmig sweep` on its K-1 workers instead")
    _allow_plugin_argument(sw)
    sw.set_defaults(fn=cmd_sweep)

    pt = sub.add_parser("plot", help="figures of an existing run folder, or several runs (or a sweep) compared")
    pt.add_argument("run_dir", nargs="+", help="a run folder; with --compare: run folders and/or sweep folders")
    pt.add_argument("--compare", action="store_true",
                    help="overlay the runs' expansion curves and final profiles, labelled with what differs "
                         "(a sweep folder: with its swept values)")
    pt.add_argument("-o", "--output", help="with --compare: the PNG to write (default compare.png, inside a "
                                           "sweep folder given alone)")
    pt.set_defaults(fn=cmd_plot)

    rs = sub.add_parser("restart", help="continue a run from its last checkpoint")
    rs.add_argument("run_dir")
    rs.add_argument("--until", help="new end time, e.g. '10 h'")
    rs.add_argument("-q", "--quiet", action="store_true")
    _allow_plugin_argument(rs)
    rs.set_defaults(fn=cmd_restart)

    ck = sub.add_parser("check", help="check the tangents of a registered type's terms")
    ck.add_argument("type", help="a registered type name, e.g. neo_hookean")
    ck.add_argument("--plugin", action="append", default=[], metavar="MODULE",
                    help="import MODULE first (as a config's plugins: list does), e.g. for a type it registers")
    ck.add_argument("--dim", type=int, action="append", help="dimensions to check (default 1 2 3)")
    _allow_plugin_argument(ck)
    ck.set_defaults(fn=cmd_check)

    _fit_parser(sub)
    return p


def _fit_parser(sub):
    f = sub.add_parser("fit", help="fit model parameters to data (weighted least squares, exact gradients)")
    f.add_argument("config")
    f.add_argument("--data", required=True, help="CSV with t and history.csv columns (units in the header: `t [h]`)")
    f.add_argument("--free", action="append", required=True, metavar="KEY[=LO..HI]",
                   help="a parameter to fit, e.g. model.flow_rule.gamma or model.traction.xi=\"1 Pa..20 Pa\"")
    f.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    f.add_argument("--allow-plugin", action="append", default=[], metavar="MODULE",
                   help="let the config's plugins: import MODULE (not an installed cellmig plugin package)")
    f.add_argument("-o", "--output", help="fit folder (default runs/<config>-fit; if that holds a fit already, the "
                                          "next free runs/<config>-fit-2, -3, ...)")
    f.add_argument("--force", action="store_true",
                   help="replace a finished or interrupted fit in the folder (only its files are removed), or write "
                        "beside files cellmig did not write (they are left alone)")
    f.add_argument("--max-runs", type=int, default=40, help="at most this many model runs (default 40; per start)")
    f.add_argument("--starts", type=int, default=1, metavar="K",
                   help="fit from K starting points (the given start and K-1 spread over the bounds), keep the best")
    f.add_argument("--check-gradient", action="store_true",
                   help="compare the sensitivities at the fit with central differences of whole runs (2 runs per parameter)")
    f.add_argument("-j", "--jobs", type=int, default=None, metavar="N",
                   help="run the independent evaluations (starts, gradient check) on N local processes (0: one per core)")
    f.set_defaults(fn=cmd_fit)


# commands that never touch PETSc: they start without it (and without MPI)
WITHOUT_PETSC = ("validate", "schema", "plugins", "plot")


# Open MPI's start-up as a singleton (a run without mpiexec): by default it initialises UCX
# (pml and osc) and contacts a daemon, a large part of a 1D run's whole process; the
# shared-memory ob1 pml, no UCX one-sided component and an isolated singleton start in a
# fraction of that (docs/accuracy.md, "Start-up"). One process needs none of what is skipped (a singleton
# would need the daemon only to spawn processes; cellmig's local workers are started by
# ProcessPoolExecutor, not MPI_Comm_spawn). Under mpiexec, and where the user set them,
# nothing is changed.
# Isolated singletons all get job family 0, so they share one session directory
# (/tmp/ompi.HOST.UID/jf.0/1), which each removes when it ends. OMPIO's `sm` shared-file-
# pointer component opens a file there at every MPI_File_open (an HDF5 checkpoint's), named
# after the checkpoint (last.h5.tmp_cid--1-0.sm, the same in every process) and a POSIX
# semaphore named after it too: with other singletons starting and ending (sweep workers, the
# companion worker, other runs) the directory vanishes under a running process, which prints
# "unable to open file for mmap" at each checkpoint and can fail H5Fcreate/H5Fopen. HDF5 never
# moves a shared file pointer, so without `sm` OMPIO takes its `lockedfile` component (a
# lock file beside the checkpoint, removed when it is closed): no state shared with other
# processes (its cost: docs/solvers.md).
SINGLETON_MPI = {"OMPI_MCA_ess_singleton_isolated": "1", "OMPI_MCA_pml": "ob1", "OMPI_MCA_osc": "^ucx",
                 "OMPI_MCA_sharedfp": "^sm"}


def quick_singleton_mpi(environ=os.environ) -> bool:
    """Set SINGLETON_MPI (as defaults) when this process will start MPI alone; True if it did."""
    from cellmig.core.launcher import launched
    if "mpi4py.MPI" in sys.modules or launched(environ):
        return False
    for k, v in SINGLETON_MPI.items():
        environ.setdefault(k, v)
    return True


def main(argv=None):
    os.environ.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
    os.environ.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    quick_singleton_mpi()
    argv = sys.argv[1:] if argv is None else list(argv)
    # PETSc's own options (-snes_monitor, -ksp_type gmres, -log_view, or anything after --)
    # go to PETSc before it starts, as in any PETSc application; the rest is cellmig's
    from cellmig.core import options as petsc_options
    argv, petsc_tokens = petsc_options.split_command_line(argv)
    args = build_parser().parse_args(argv)
    from cellmig.config import trust
    trust.allow(getattr(args, "allow_plugin", None) or ())   # before the early worker forks
    from cellmig.app import executor
    if args.command == "run":
        executor.start_early_worker(petsc_tokens)     # the error estimate's companions on the second core
    try:
        if petsc_tokens or args.command not in WITHOUT_PETSC:
            try:
                petsc_options.init(petsc_tokens, comm=executor.petsc_comm())
            except ValueError as exc:
                say(f"error: {exc}", err=True)
                sys.exit(EXIT_CONFIG)
        code = args.fn(args)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except KeyboardInterrupt:
        code = 130
    finally:
        executor.stop_early_worker()
    sys.exit(code)


if __name__ == "__main__":
    from cellmig.config import trust
    trust.drop_cwd_from_path()       # `python -m cellmig.cli` put it first, as cellmig/__main__.py says
    main()
