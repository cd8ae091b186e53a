"""`cellmig restart`: a run continued from its checkpoint, in its own folder.

The folder is claimed before anything is read; a config that names a plugin module not
allowed, a type this installation lacks (named with the package that supplied it), a damaged
checkpoint or an end time not after it are each one line, exit status 2 (the last a warning,
exit 0, recorded in run.json).
"""
from __future__ import annotations

import json
import os
import sys

from cellmig.app.messages import EXIT_CONFIG, config_error, rank, say


def restart(run: str, until_text: str | None = None, quiet: bool = False) -> int:
    """`cellmig restart RUN [--until T]`: the run continued from its checkpoint in its own
    folder (claimed for the whole restart); the exit status."""
    from cellmig.core.checkpoint import find
    ck = find(os.path.join(run, "checkpoints"))
    cfgp = os.path.join(run, "config.resolved.yaml")
    if ck is None or not os.path.exists(cfgp):
        say(f"error: {run}: no checkpoint to restart from (need checkpoints/last.h5 or last.npz, and "
            "config.resolved.yaml)", err=True)
        return EXIT_CONFIG
    from cellmig.app import folders
    from cellmig.app.executor import own_comm
    # held from here to the end: nothing else writes the folder meanwhile
    claimed = folders.claim_or_exit(own_comm(), run, "restart", sys.argv)
    if isinstance(claimed, int):      # said on rank 0
        return claimed
    try:
        return _restart(run, until_text, quiet, ck, cfgp, claimed)
    finally:
        if claimed.lock is not None:
            claimed.lock.release()


def _restart(run, until_text, quiet, ck, cfgp, claimed):
    from cellmig.config import ConfigError, PluginRefused, load_config
    try:
        cfg, _ = load_config(cfgp)
    except PluginRefused as exc:         # a shared folder's config names a module: not imported
        return config_error(exc)
    except ConfigError as exc:
        missing = _missing_plugins(run)
        for m in missing:
            say(f"error: {run}: cannot restart: {m}", err=True)
        return EXIT_CONFIG if missing else config_error(exc)
    from cellmig.core.checkpoint import CheckpointError, inspect
    from cellmig.app.executor import own_comm
    try:
        record = inspect(ck, own_comm())   # a truncated or foreign file: one line, before any mesh exists
    except CheckpointError as exc:
        say(f"error: {exc}", err=True)
        return EXIT_CONFIG
    if until_text is not None:
        from cellmig.config.units import UnitError, to_internal
        try:
            until = to_internal(until_text, "s")
        except UnitError as exc:
            say(f"error: --until: {exc}", err=True)
            return EXIT_CONFIG
        shown = f"{until:g} s"
        cfg["time"]["end"] = max(cfg["time"]["end"], until)
    else:
        until = cfg["time"]["end"]
    t_ck = float(record["t"])
    if until <= t_ck + 1e-9 * max(1.0, abs(t_ck)):
        what = (f"restart --until {shown} is not after the checkpoint at t = {t_ck:g} s" if until_text is not None
                else f"the run already reached its end time {until:g} s (checkpoint at t = {t_ck:g} s; give --until)")
        msg = f"{what}: nothing to run"
        say(f"warning: {msg}", err=True)
        if rank() == 0:
            _note_warning(run, msg)
        return 0
    from cellmig.app.runner import run_config
    return run_config(cfg, run, quiet, t_end=until, restart_from=ck, claimed=claimed)


def _missing_plugins(run) -> list[str]:
    """The types a run used (run.json -> types) that this installation cannot provide,
    each with the package and version that supplied it."""
    from cellmig import registries
    regs = {"model.reduction": registries.REDUCTIONS, "model.material": registries.MATERIALS,
            "model.traction": registries.TRACTIONS, "model.flow_rule": registries.FLOW_RULES,
            "model.substrate": registries.SUBSTRATES, "output.writer": registries.WRITERS,
            "domain": registries.DOMAINS}
    try:
        types = json.load(open(os.path.join(run, "run.json"))).get("types") or {}
    except (OSError, ValueError):
        return []
    out = []
    for sec, o in sorted(types.items()):
        reg = regs.get(sec)
        if reg is None or o.get("type") in reg:
            continue
        if o.get("package"):
            out.append(f"{sec} type {o['type']!r} came from the package {o['package']} {o.get('version')}, which is "
                       f"not installed (pip install '{o['package']}=={o.get('version')}')")
        else:
            out.append(f"{sec} type {o['type']!r} came from the module {o.get('module')}, which is not importable "
                       "here (put it on PYTHONPATH)")
    return out


def _note_warning(run, msg):
    """Add a warning to a run folder's run.json (and its log) without changing its status;
    called by a restart holding the folder, so a run or segment still `running` was killed."""
    import datetime as dt

    from cellmig.core.output import atomic_write
    from cellmig.app.folders import KILLED, mark_killed
    p = os.path.join(run, "run.json")
    try:
        info = json.load(open(p))
    except (OSError, ValueError):
        return
    info.setdefault("warnings", []).append(msg)
    if isinstance(info.get("segments"), list):
        info["segments"] = mark_killed(info["segments"])
    if info.get("status") == "running":
        info.update(status="killed", reason=KILLED)
    atomic_write(p, json.dumps(info, indent=2, default=str))
    with open(os.path.join(run, "run.log"), "a") as fh:
        fh.write(f"{dt.datetime.now().strftime('%H:%M:%S')} warning: {msg}\n")
