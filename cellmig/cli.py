"""The `cellmig` command: run, validate, schema, plugins, sweep, plot, restart, check.

Config errors are found before any mesh or PETSc object exists and end with exit status 2
and one line `file:line: path: what was expected` (no traceback). Under mpiexec only rank
0 prints.
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import re
import sys

EXIT_CONFIG = 2


def _rank():
    try:
        from mpi4py import MPI
        return MPI.COMM_WORLD.Get_rank()
    except Exception:  # pragma: no cover
        return 0


def say(msg, err=False):
    if _rank() == 0:
        print(msg, file=sys.stderr if err else sys.stdout, flush=True)


def _load(path, sets):
    from cellmig.config import ConfigError, load_config
    try:
        return load_config(path, sets)
    except ConfigError as exc:
        say(f"error: {exc}", err=True)
        raise SystemExit(EXIT_CONFIG)


def cmd_validate(a):
    cfg, _ = _load(a.config, a.set)
    say(f"{a.config}: valid ({cfg['name']}; {cfg['domain']['type']}, {cfg['model']['reduction']['type']}, "
        f"end {cfg['time']['end']:g} s)")
    return 0


def cmd_schema(a):
    from cellmig.config import json_schema
    from cellmig.registries import load_builtins
    load_builtins()
    say(json.dumps(json_schema(), indent=2, default=str))
    return 0


def cmd_plugins(a):
    from cellmig.registries import ALL, load_builtins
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


def _execute(cfg, folder_path, quiet, t_end=None, restart_from=None, argv=None):
    from mpi4py import MPI

    from cellmig.config import resolved_yaml
    from cellmig.core.checkpoint import CheckpointError
    from cellmig.runner import RunFolder, die_everywhere, execute
    from cellmig.simulation import Simulation
    comm = MPI.COMM_WORLD
    folder = RunFolder(folder_path, comm, quiet=quiet)
    try:
        folder.open(argv or sys.argv, resolved_yaml(cfg), restart=restart_from is not None)
        folder.log(f"cellmig {cfg['name']!r} -> {folder.path}")
        factory = lambda: Simulation(cfg, folder.path, comm, quiet=True, log=lambda m: folder.log(m))
        return execute(factory, folder, float(t_end if t_end is not None else cfg["time"]["end"]), cfg,
                       restart_from=restart_from)
    except PermissionError as exc:
        say(f"error: {exc}", err=True)
        return 1
    except CheckpointError as exc:       # raised on every rank alike (a checkpoint for another mesh)
        folder.finish("failed", str(exc))
        say(f"error: {exc}", err=True)
        return EXIT_CONFIG
    except OSError as exc:
        # a full disk or a vanished folder mid-run: what was written before is intact (every
        # file is written beside and renamed, the history is appended row by row)
        msg = f"{exc.strerror or exc} while writing {exc.filename or folder.path}; the run stopped, files written before are intact"
        folder.finish("failed", msg)
        say(f"error: {msg}", err=True)
        if comm.Get_size() > 1:
            comm.Abort(1)
        return 1
    except Exception as exc:
        if comm.Get_size() == 1:
            folder.finish("failed", f"{type(exc).__name__}: {exc}")
            say(f"error: {type(exc).__name__}: {exc}", err=True)
            return 1
        die_everywhere(comm, folder, exc)
        return 1


def cmd_run(a):
    cfg, _ = _load(a.config, a.set)
    return _execute(cfg, _run_folder(cfg, a.config, a.output), a.quiet)


def cmd_restart(a):
    from cellmig.config import ConfigError, load_config
    run = a.run_dir
    from cellmig.core.checkpoint import find
    ck = find(os.path.join(run, "checkpoints"))
    cfgp = os.path.join(run, "config.resolved.yaml")
    if ck is None or not os.path.exists(cfgp):
        say(f"error: {run}: no checkpoint to restart from (need checkpoints/last.h5 or last.npz, and "
            "config.resolved.yaml)", err=True)
        return EXIT_CONFIG
    try:
        cfg, _ = load_config(cfgp)
    except ConfigError as exc:
        say(f"error: {exc}", err=True)
        return EXIT_CONFIG
    from mpi4py import MPI

    from cellmig.core.checkpoint import CheckpointError, inspect
    try:
        inspect(ck, MPI.COMM_WORLD)      # a truncated or foreign file: one line, before any mesh exists
    except CheckpointError as exc:
        say(f"error: {exc}", err=True)
        return EXIT_CONFIG
    if a.until is not None:
        from cellmig.config.units import UnitError, to_internal
        try:
            until = to_internal(a.until, "s")
        except UnitError as exc:
            say(f"error: --until: {exc}", err=True)
            return EXIT_CONFIG
        cfg["time"]["end"] = max(cfg["time"]["end"], until)
    else:
        until = cfg["time"]["end"]
    return _execute(cfg, run, a.quiet, t_end=until, restart_from=ck)


def cmd_plot(a):
    from cellmig.plotting import plot_run
    if not os.path.isdir(a.run_dir) or not os.path.exists(os.path.join(a.run_dir, "history.csv")):
        say(f"error: {a.run_dir}: not a run folder (no history.csv)", err=True)
        return EXIT_CONFIG
    if _rank() == 0:
        for p in plot_run(a.run_dir):
            print(p)
    return 0


def _slug(s):
    return re.sub(r"[^A-Za-z0-9_.=+-]+", "_", s)


def cmd_sweep(a):
    from cellmig.config import ConfigError, load_config
    from mpi4py import MPI
    axes = []
    for item in a.param:
        if "=" not in item:
            say(f"error: --param {item!r}: expected KEY=V1,V2,...", err=True)
            return EXIT_CONFIG
        key, _, vals = item.partition("=")
        axes.append((key.strip(), [v.strip() for v in vals.split(",") if v.strip()]))
    points = list(itertools.product(*[[(k, v) for v in vs] for k, vs in axes]))
    # validate every point before running any
    cfgs = []
    for pt in points:
        sets = list(a.set) + [f"{k}={v}" for k, v in pt]
        try:
            cfg, _ = load_config(a.config, sets)
        except ConfigError as exc:
            say(f"error: {exc}", err=True)
            return EXIT_CONFIG
        cfgs.append(cfg)
    base = a.output or os.path.join("runs", os.path.splitext(os.path.basename(a.config))[0] + "-sweep")
    comm = MPI.COMM_WORLD
    if comm.Get_rank() == 0:
        os.makedirs(base, exist_ok=True)
    comm.Barrier()
    keys = [k for k, _ in axes]
    rows = []
    status_any_failed = False
    for pt, cfg in zip(points, cfgs):
        name = "_".join(_slug(f"{k.split('.')[-1]}={v}") for k, v in pt)
        d = os.path.join(base, name)
        done = False
        if comm.Get_rank() == 0 and os.path.exists(os.path.join(d, "run.json")):
            try:
                done = json.load(open(os.path.join(d, "run.json"))).get("status") == "completed"
            except ValueError:
                done = False
        done = comm.bcast(done, root=0)
        if done:
            say(f"[sweep] {name}: completed earlier, skipped")
            code = 0
        else:
            say(f"[sweep] {name}: running")
            code = _execute(cfg, d, True)
        info = {}
        if comm.Get_rank() == 0:
            try:
                info = json.load(open(os.path.join(d, "run.json")))
            except (OSError, ValueError):
                info = {"status": "failed", "reason": "no run.json"}
        status_any_failed |= code != 0
        if comm.Get_rank() == 0:
            s = info.get("summary") or {}
            rows.append([name] + [v for _, v in pt] + [info.get("status"), s.get("x_min"), s.get("x_max"),
                         s.get("x_centroid"), s.get("sigma_xx_max"), info.get("wall_seconds"), info.get("reason") or ""])
            _write_summary(base, keys, rows)
    if comm.Get_rank() == 0:
        from cellmig.plotting import plot_sweep
        plot_sweep(base, [(r[0], os.path.join(base, r[0])) for r in rows])
        say(f"[sweep] summary: {os.path.join(base, 'summary.csv')}")
    return 1 if status_any_failed else 0


def _write_summary(base, keys, rows):
    import csv
    tmp = os.path.join(base, "summary.csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["point"] + keys + ["status", "x_min", "x_max", "x_centroid", "sigma_xx_max", "wall_seconds", "reason"])
        w.writerows(rows)
    os.replace(tmp, os.path.join(base, "summary.csv"))


def cmd_check(a):
    from cellmig.checking import check_type
    ok, report = check_type(a.type, dims=a.dim)
    say(report)
    return 0 if ok else 1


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
    r.set_defaults(fn=cmd_run)

    v = sub.add_parser("validate", help="check a config without running it")
    v.add_argument("config")
    v.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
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
    sw.add_argument("-o", "--output", help="sweep folder (default runs/<config>-sweep)")
    sw.set_defaults(fn=cmd_sweep)

    pt = sub.add_parser("plot", help="figures of an existing run folder")
    pt.add_argument("run_dir")
    pt.set_defaults(fn=cmd_plot)

    rs = sub.add_parser("restart", help="continue a run from its last checkpoint")
    rs.add_argument("run_dir")
    rs.add_argument("--until", help="new end time, e.g. '10 h'")
    rs.add_argument("-q", "--quiet", action="store_true")
    rs.set_defaults(fn=cmd_restart)

    ck = sub.add_parser("check", help="check the tangents of a registered type's terms")
    ck.add_argument("type", help="a registered type name, e.g. neo_hookean")
    ck.add_argument("--dim", type=int, action="append", help="dimensions to check (default 1 2 3)")
    ck.set_defaults(fn=cmd_check)
    return p


def main(argv=None):
    os.environ.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
    os.environ.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    args = build_parser().parse_args(argv)
    try:
        code = args.fn(args)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except KeyboardInterrupt:
        code = 130
    sys.exit(code)


if __name__ == "__main__":
    main()
