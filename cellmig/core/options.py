"""PETSc's options database, shared by the command line, the config and cellmig's defaults.

Precedence, as every PETSc application has it: the command line wins over the config
(`solver.petsc_options`), which wins over cellmig's defaults. Each solver reads the database
under one documented prefix (README, "A first run"):

    ""          the run's time integrator (TS, its SNES, KSP and PC): `-snes_monitor`,
                `-ksp_type gmres -pc_type ilu`, `-ts_monitor` reach it as in any PETSc tutorial
                (the time step and span are the config's `time.*`: `-ts_dt`, `-ts_max_time` … are refused)
    "steady_"   the steady Newton solve (`Problem.solve_steady`)

cellmig writes its defaults and the config's options into the global database only where the
user has not given the option, remembers what it wrote, and takes it out again when that
solver is destroyed or the next solver of the same prefix is set up — so one problem's
options never leak into the next one made in the same process, and the user's options are
never overwritten.
"""
from __future__ import annotations

import os
import re
import sys

# keys (prefix included, no leading dash) that cellmig itself wrote into the database
_written: dict[str, set[str]] = {}
# keys that came from the command line (see `init`), kept so that `release` never drops them
_user: set[str] = set()
# the command line's PETSc options as given to `init`
_tokens: list[str] = []

_PETSC_FLAG = re.compile(r"^-[A-Za-z][A-Za-z0-9_]+$")


def split_command_line(argv: list[str]) -> tuple[list[str], list[str]]:
    """(cellmig's arguments, PETSc's options). PETSc's are everything after `--`, and before it
    every single-dash word of two or more letters (`-snes_monitor`, `-ksp_type gmres`) with its
    value, the next word unless that starts with a dash or is a path (the config, a run folder)."""
    if "--" in argv:
        i = argv.index("--")
        ours, petsc = _split(argv[:i])
        return ours, petsc + argv[i + 1:]
    return _split(argv)


def _split(argv):
    ours, petsc = [], []
    i = 0
    while i < len(argv):
        a = argv[i]
        if _PETSC_FLAG.match(a) and not ours[-1:] == ["--set"] and not ours[-1:] == ["--param"]:
            petsc.append(a)
            nxt = argv[i + 1] if i + 1 < len(argv) else None
            if nxt is not None and not _is_flag(nxt) and not _is_path(nxt):
                petsc.append(nxt)
                i += 1
        else:
            ours.append(a)
        i += 1
    return ours, petsc


def _is_path(word: str) -> bool:
    """A config or a run folder (cellmig's positional arguments), never an option's value."""
    return word.endswith((".yaml", ".yml", ".json")) or os.path.exists(word)


def _is_flag(word: str) -> bool:
    if not word.startswith("-"):
        return False
    try:
        float(word)          # a negative number is a value (-snes_lag_jacobian -2)
        return False
    except ValueError:
        return True


def parse(tokens: list[str]) -> dict[str, str]:
    """`-a 1 -b -c x` → {"a": "1", "b": "", "c": "x"}."""
    out: dict[str, str] = {}
    i = 0
    while i < len(tokens):
        t = tokens[i]
        if not t.startswith("-"):
            raise ValueError(f"PETSc option value {t!r} without an option before it")
        key = t.lstrip("-")
        val = ""
        if i + 1 < len(tokens) and not _is_flag(tokens[i + 1]):
            val = tokens[i + 1]
            i += 1
        out[key] = val
        i += 1
    return out


# the run's time span and step are the config's (time.*): the run loop, its outputs and its
# progress are laid out on them, so PETSc's own keys for them are refused, not ignored
CONFIG_OWNED = {"ts_time_step": "time.dt", "ts_dt": "time.dt", "ts_max_time": "time.end",
                "ts_final_time": "time.end", "ts_max_steps": "time.end", "ts_init_time": "time.end"}


def init(petsc_tokens: list[str], comm=None) -> dict[str, str]:
    """Hand the command line's PETSc options to PETSc: before PETSc is imported through
    petsc4py.init (so that `-log_view`, `-malloc_debug` … work as they do in C), else into the
    database directly. Returns them as a dict. `comm`: what PETSc is initialised on (its
    PETSC_COMM_WORLD; default MPI.COMM_WORLD), if it is not initialised yet."""
    opts = parse(petsc_tokens)
    for k in opts:
        if k in CONFIG_OWNED:
            raise ValueError(f"-{k}: the run's time steps and span are the config's; use "
                             f"--set {CONFIG_OWNED[k]}=VALUE (with its unit), or cellmig restart --until")
    if "petsc4py.PETSc" not in sys.modules:
        import petsc4py
        petsc4py.init([sys.argv[0] if sys.argv else "cellmig"] + list(petsc_tokens), comm=comm)
    from petsc4py import PETSc
    db = PETSc.Options()
    for k, v in opts.items():
        db.setValue(k, v)
    if "log_view" in opts and not PETSc.Log.isActive():
        PETSc.Log.begin()
    _user.update(opts)
    _tokens[:] = list(petsc_tokens)
    return opts


def command_line_tokens() -> list[str]:
    """The PETSc options given to `init` (the command line's), as given: for worker processes."""
    return list(_tokens)


def user_options() -> set[str]:
    """Keys the user set (the command line, or PETSc's own sources: PETSC_OPTIONS, .petscrc)."""
    from petsc4py import PETSc
    mine = set().union(*_written.values()) if _written else set()
    return set(PETSc.Options().getAll()) - mine | _user


def apply(prefix: str, options: dict) -> dict[str, str]:
    """Write `options` (defaults updated by the config) under `prefix`, except where the user
    gave the option. Takes out first what an earlier solver of this prefix left. Returns the
    options in force for this solver, for the record: {key: {"value", "from": "cellmig"
    (a default or the config) or "user" (the command line, PETSC_OPTIONS)}}."""
    from petsc4py import PETSc
    db = PETSc.Options()
    release(prefix)
    given = user_options()
    written = set()
    for k, v in options.items():
        key = prefix + str(k).lstrip("-")
        if key in given:
            continue
        db.setValue(key, _text(v))
        written.add(key)
    _written[prefix] = written
    all_now = db.getAll()
    return {k: {"value": all_now[k], "from": "cellmig" if k in written else "user"}
            for k in sorted(all_now) if k in written or (k in given and k.startswith(prefix))}


def release(prefix: str) -> None:
    """Take out what cellmig wrote under `prefix` (the user's options stay)."""
    from petsc4py import PETSc
    db = PETSc.Options()
    for key in _written.pop(prefix, ()):
        if key not in _user:
            db.delValue(key)


def _text(v) -> str:
    if v is None or v is True:
        return ""
    if v is False:
        return "false"
    return str(v)


def write_log_view(path: str, comm) -> bool:
    """If the user asked for `-log_view`, write PETSc's performance summary to `path` (rank 0
    writes; a collective call). Returns whether it was written."""
    from petsc4py import PETSc
    if not PETSc.Options().hasName("log_view") or not PETSc.Log.isActive():
        return False
    viewer = PETSc.Viewer().createASCII(os.fspath(path), comm=comm)
    PETSc.Log.view(viewer)
    viewer.destroy()
    return True
