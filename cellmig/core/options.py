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
        start_petsc(sys.argv[0] if sys.argv else "cellmig", petsc_tokens, comm)
    from petsc4py import PETSc
    db = PETSc.Options()
    for k, v in opts.items():
        db.setValue(k, v)
    if "log_view" in opts and not PETSc.Log.isActive():
        PETSc.Log.begin()
    _user.update(opts)
    _tokens[:] = list(petsc_tokens)
    return opts


# PETSc reads these of the current directory at start-up, after ~/.petscrc: a folder one
# cds into (someone else's) would set any option, a debugger or a file to write included
CWD_RC = (".petscrc", "petscrc")


def start_petsc(program: str, petsc_tokens, comm=None, warn=True) -> None:
    """petsc4py.init with PETSc's own option sources but the current directory's: the user's
    ~/.petscrc and PETSC_OPTIONS are read as PETSc reads them, in its order (~/.petscrc, then
    PETSC_OPTIONS, then the command line), and ./.petscrc, ./petscrc are not (said on stderr,
    rank 0, when `warn`). A collective call on `comm` (default MPI.COMM_WORLD)."""
    import petsc4py
    from mpi4py import MPI
    comm = MPI.COMM_WORLD if comm is None else comm
    home = os.path.join(os.path.expanduser("~"), ".petscrc")
    # PETSc reads an options file on rank 0 only: rank 0 decides whether there is one
    found = comm.bcast(_start_files(home) if comm.Get_rank() == 0 else None, root=0)
    args = [program, "-skip_petscrc"]
    if found["home"]:
        args += ["-options_file", home]
    env = os.environ.get("PETSC_OPTIONS", "").strip()
    if found["home"] and env:
        # -options_file is read with the command line, after PETSC_OPTIONS: said again after it
        args += _env_tokens(env)
    petsc4py.init(args + list(petsc_tokens), comm=comm)
    if warn and comm.Get_rank() == 0:
        for name in found["skipped"]:
            sys.stderr.write(f"warning: ./{name} in the current folder was not read (PETSc options from a "
                             f"folder could be anyone's); give them on the command line: cellmig ... -- "
                             f"$(grep -v '^#' {name})\n")


def _start_files(home: str) -> dict:
    skipped = []
    for name in CWD_RC:
        if os.path.isfile(name) and not (os.path.isfile(home) and os.path.samefile(name, home)):
            skipped.append(name)
    return {"home": os.path.isfile(home), "skipped": skipped}


def _env_tokens(env: str) -> list[str]:
    import shlex
    try:
        return shlex.split(env)
    except ValueError:
        return env.split()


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


# -- what a config may ask of PETSc ----------------------------------------------------------
#
# The command line is the user's and keeps PETSc's full freedom. A config (solver.petsc_options)
# may come from someone else, so what it gives PETSc must not run programs, import code, read
# other files or write outside the run folder. Option names are matched by the words in them,
# whatever the prefix (`fieldsplit_0_ksp_view` is a `ksp_view`).
_REFUSED_WORDS = (
    ("debugger", "starts a debugger"), ("debug_terminal", "runs a terminal program"),
    ("emacs", "runs an editor"), ("python", "imports Python code"),
    ("options_file", "reads another file of options"), ("options_string", "gives PETSc further options unread"),
    ("display", "opens an X display"), ("x_virtual", "starts an X server"), ("saws", "starts a web server"),
    ("socket", "opens a network connection"), ("history", "writes a file of its own"),
    ("viewer_", "sets where viewers write"), ("filename", "names a file"), ("dirname", "names a folder"),
    ("tmpdir", "names a folder"), ("file_template", "names files"), ("trajectory", "writes files of its own"),
)
# options whose value is a file name (or a template of them), not a viewer
_FILE_VALUED = ("info", "log_trace", "log_mpe", "malloc_dump")
# viewer types a config may name, and for which a file name is a file (draw: no file)
_FILE_VIEWERS = ("ascii", "binary", "hdf5", "vtk")
_ALL_VIEWERS = ("ascii", "binary", "draw", "socket", "matlab", "saws", "vtk", "hdf5", "glvis", "exodusii",
                "adios", "cgns", "pvtk", "mathematica", "string", "vu", "python")
FOLDER_ONLY = "a config's viewers and files stay in the run folder (a relative name); the command line may say more"
OWN_FILES = "a config's viewers write files of their own there"
# folder (real path) -> the names a config's viewers were given there (`confine`), for the run's record
_viewer_files: dict[str, set[str]] = {}


def _file_valued(key: str) -> bool:
    return key in _FILE_VALUED or ("monitor" in key and key.endswith("_vtk"))


def _viewer_valued(key: str) -> bool:
    return "view" in key or "monitor" in key


def config_option_refusals(options: dict, reserved=None) -> list[tuple[str, str]]:
    """(key, why) for each option of a config's solver.petsc_options that it may not give:
    one that runs a program, imports code, reads another file, or writes outside the run
    folder (an absolute name, `..`), or, with `reserved(name)` (a name relative to the run
    folder), onto a file the caller keeps for itself. [] when every one may be given."""
    out = []
    for k, v in (options or {}).items():
        key, text = str(k).lstrip("-"), _text(v)
        why = _refusal(key, text)
        if why is None and reserved is not None:
            why = next((_reserved_refusal(n) for n in _file_names(key, text) if reserved(_relative(n))), None)
        if why:
            out.append((str(k), why))
    return out


def _file_names(key: str, text: str) -> list[str]:
    """The file names an option (one `_refusal` lets through) makes PETSc write, relative to the run folder."""
    if not text:
        return []
    if _file_valued(key):
        return [text]
    if not _viewer_valued(key):
        return []
    names = []
    for part in text.split(","):
        vtype, name, _, _ = _split_viewer(part.strip())
        if name is None and vtype.lower().endswith("binary"):
            name = "binaryoutput"
        if name and not (vtype.lower() == "draw" or (vtype.lower() in ("", "ascii") and name in ("stdout", "stderr"))):
            names.append(name)
    return names


def _relative(name: str) -> str:
    return os.path.normpath(name).replace(os.sep, "/")


def _reserved_refusal(name: str) -> str:
    return f"{name!r} is one of cellmig's own files in the run folder; {OWN_FILES} (another name)"


def _refusal(key: str, value: str) -> str | None:
    for word, why in _REFUSED_WORDS:
        if word in key:
            return f"{why}; not from a config (give -{key} on the command line)"
    if value.strip().lower() in ("python", "shell"):
        return f"type {value!r} runs code a config cannot give; not from a config"
    if _file_valued(key):
        return _name_refusal(value) if value else None
    if _viewer_valued(key):
        for part in value.split(","):
            why = _viewer_refusal(part)
            if why:
                return why
        return None
    if "/" in value or "\\" in value or value.startswith("~"):
        return f"{value!r} looks like a path; {FOLDER_ONLY}"
    return None


def _split_viewer(spec: str):
    """(type, file name, format, mode) of PETSc's `[type][:name[:format[:mode]]]`; name None
    when there is no first colon."""
    vtype, sep, rest = spec.partition(":")
    if not sep:
        return vtype, None, "", ""
    name, _, rest = rest.partition(":")
    fmt, _, mode = rest.partition(":")
    return vtype, name, fmt, mode


def _viewer_refusal(spec: str) -> str | None:
    spec = spec.strip()
    vtype, name, _, _ = _split_viewer(spec)
    vt = vtype.lower()
    if name is None:
        # a bare word: PETSc takes the viewer type it ends with (binary writes `binaryoutput`
        # in the current folder, socket connects); a number or true/false is no viewer at all
        known = next((t for t in _ALL_VIEWERS if vt.endswith(t)), None)
        if known in (None, "ascii", "draw", "binary"):       # binary: confine() names its file
            return None if "/" not in spec else f"{spec!r} looks like a path; {FOLDER_ONLY}"
        if known in _FILE_VIEWERS:
            return f"viewer {spec!r} needs a file name (e.g. {known}:out.{'h5' if known == 'hdf5' else known})"
        return f"viewer {spec!r} ({known}) is not one a config may use (ascii, binary, hdf5, vtk to a file; draw)"
    if vt == "draw":
        return None if name in ("", "x", "null") else f"viewer {spec!r} writes a file of its own; not from a config"
    if vt not in ("",) + _FILE_VIEWERS:
        return f"viewer type {vtype!r} is not one a config may use (ascii, binary, hdf5, vtk to a file; draw)"
    if name.startswith("daos"):
        return f"viewer {spec!r} writes to an object store; not from a config"
    if vt in ("", "ascii") and name in ("", "stdout", "stderr"):
        return None
    if not name:
        return f"viewer {spec!r} needs a file name (e.g. {vt}:out.{'bin' if vt == 'binary' else vt})"
    return _name_refusal(name)


def _name_refusal(name: str) -> str | None:
    if os.path.isabs(name) or name.startswith("~"):
        return f"{name!r} is an absolute path; {FOLDER_ONLY}"
    if ".." in name.replace("\\", "/").split("/"):
        return f"{name!r} leaves the run folder; {FOLDER_ONLY}"
    return None


def confine(options: dict, folder: str | None, comm=None, reserved=None, own=None) -> dict:
    """A config's options with every viewer's or file option's relative file name made the
    path inside `folder` (PETSc would open it relative to the current directory). Without a
    folder (a companion run, a library call) those options are left out. Raises ValueError
    for an option config_option_refusals refuses, a name that is a symbolic link or reaches
    outside the folder through one, a name `reserved(rel)` keeps, or a file already in the
    folder that `own()` (the names this run may overwrite: its record) does not list. Rank 0
    looks at the folder; every rank gets its answer (a collective call on `comm`)."""
    answer = None
    if comm is None or comm.Get_rank() == 0:
        try:
            answer = (True, _confined(options or {}, folder, _Guard(reserved, own)))
        except ValueError as exc:
            answer = (False, str(exc))
    if comm is not None and comm.Get_size() > 1:
        answer = comm.bcast(answer, root=0)
    ok, value = answer
    if not ok:
        raise OptionRefused(value)
    return value


class OptionRefused(ValueError):
    """A config's PETSc option refused when the run starts: raised on every rank alike."""


class _Guard:
    """What a config's file name in the run folder may not be: a name the caller keeps
    (cellmig's own files), or a file there before the run that is not the run's own."""

    def __init__(self, reserved=None, own=None):
        self.reserved, self.own, self._own = reserved, own, None

    def check(self, root: str, path: str, name: str, key) -> None:
        rel = _relative(os.path.relpath(path, root))
        if self.reserved is not None and self.reserved(rel):
            raise ValueError(f"solver.petsc_options.{key}: {_reserved_refusal(name)}")
        if os.path.lexists(path):
            if self._own is None:
                self._own = set(self.own() if self.own else ())
            if rel not in self._own and rel not in _viewer_files.get(root, ()):   # nor this process's run
                raise ValueError(f"solver.petsc_options.{key}: {name!r} was in the run folder before this run "
                                 f"and is not the run's ({OWN_FILES}): remove it, choose another name, "
                                 f"or give the option on the command line")
        _viewer_files.setdefault(root, set()).add(rel)


def viewer_files(folder: str) -> list[str]:
    """The names (relative to `folder`) a config's viewers were given there, on rank 0: files the run writes."""
    return sorted(_viewer_files.get(os.path.realpath(folder), ()))


def _confined(options: dict, folder: str | None, guard=None) -> dict:
    out = {}
    guard = guard or _Guard()
    root = os.path.realpath(folder) if folder else None
    for k, v in options.items():
        key, text = str(k).lstrip("-"), _text(v)
        why = _refusal(key, text)
        if why:
            raise ValueError(f"solver.petsc_options.{k}: {why}")
        if _file_valued(key) and text:
            new = _inside(root, text, k, guard)
        elif _viewer_valued(key) and text:
            parts = [_confined_viewer(root, p, k, guard) for p in text.split(",")]
            new = None if None in parts else ",".join(parts)
        else:
            new = v
        if new is not None:
            out[k] = new
    return out


def _confined_viewer(root, spec: str, key, guard):
    vtype, name, fmt, mode = _split_viewer(spec.strip())
    if name is None and vtype.lower().endswith("binary"):     # PETSc's default: binaryoutput in the cwd
        vtype, name = "binary", "binaryoutput"
    if name is None or vtype.lower() == "draw" or (vtype.lower() in ("", "ascii") and name in ("", "stdout", "stderr")):
        return spec
    path = _inside(root, name, key, guard)
    return None if path is None else ":".join([vtype, path, fmt, mode]).rstrip(":")


def _inside(root: str | None, name: str, key, guard) -> str | None:
    """`name` as a path inside the folder `root` (None without a folder), as `guard` allows."""
    if root is None:
        return None
    path = os.path.join(root, name)
    real = os.path.realpath(path)
    if os.path.islink(path) or os.path.commonpath([root, real]) != root:
        raise ValueError(f"solver.petsc_options.{key}: {name!r} in the run folder is a symbolic link or "
                         f"reaches outside it ({real}); {FOLDER_ONLY}")
    guard.check(root, path, name, key)
    return path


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
