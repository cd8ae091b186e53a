"""Run, sweep and fit folders: what cellmig wrote into them, whether a command may write
there, and which process is writing them.

A folder is cellmig's as its record says: `run.json` (a run), `fit.json` (a fit), or a
sweep's `summary.csv` beside its points' run folders. The record's `written` lists, relative
to the folder, every file cellmig wrote there (and each directory it created, ending in `/`).
Replacing a run or a fit removes those files one by one, and a directory only once it is
empty; nothing else in the folder is touched. Inside a run folder the fixed names cellmig has
always used (`RUN_NAMES` at the top, its own `.vtu`/`.pvtu` pieces in `fields/` and
checkpoint files in `checkpoints/`) count as written too: a folder of an older cellmig has no
`written`, and a run killed between two updates of its record wrote some of them unrecorded.
Those names are cellmig's alone because a run never starts beside a file that bears one
(`collision`).

`.cellmig.lock` is held (fcntl.flock) by the process writing the folder for its whole life.
The kernel releases it when that process ends, however it ends, so a lock left by a killed
process never blocks the next one, and a live holder refuses a second process at once; the
file also names its holder (pid, host, command, since) for that refusal.
"""
from __future__ import annotations

import datetime as _dt
import fcntl
import json
import os
import socket
import sys
import time
from dataclasses import dataclass, field

from cellmig.config.run_files import (FIT_NAMES, KEPT, LOCK, RUN_NAMES, SWEEP_NAMES, SWEEP_RECORD,  # noqa: F401
                                      cellmig_named)

KEY = "written"

class FolderRefused(Exception):
    """A command may not write into this folder (exit status 2): the message says why and what to do."""


class FolderBusy(FolderRefused):
    """Another live process holds the folder's lock."""


# -- the record of what cellmig wrote ---------------------------------------------------------

def snapshot(path: str, walk=("fields", "checkpoints")) -> set[str]:
    """The files under `path` (relative; directories end in `/`), without descending into
    directories other than `walk`: what was there before a run, against which its own files
    are told apart. A folder beside a user's big tree costs one listing, not a walk of it."""
    return _entries(path, skip=lambda d: d not in walk)


def _entries(path: str, skip) -> set[str]:
    out: set[str] = set()
    for root, dirs, files in os.walk(path):
        rel = os.path.relpath(root, path)
        rel = "" if rel == "." else rel.replace(os.sep, "/") + "/"
        for d in dirs:
            out.add(rel + d + "/")
        if not rel:
            dirs[:] = [d for d in dirs if not skip(d) and not os.path.islink(os.path.join(root, d))]
        out.update(rel + f for f in files)
    out.discard(LOCK)
    return out


def written(path: str, before: set[str], kept=(), always=(), own=cellmig_named) -> list[str]:
    """What cellmig wrote into `path` since `before` (a `snapshot`), with the earlier record
    `kept` (a restart's) and the files it always writes (`always`: there before, or about to be).
    A new file counts only if it bears one of cellmig's names (`own`) or lies in a directory
    the run created: one a user drops beside a running run stays theirs."""
    known = {d[:-1] for d in before if d.endswith("/") and "/" not in d[:-1]}
    skipped = {d for d in known if d not in ("fields", "checkpoints")}
    now = _entries(path, skip=lambda d: d in skipped)
    new = {e for e in now if e not in before and (own(e) or e.split("/")[0] + "/" not in before and "/" in e)}
    return sorted(set(kept) | new | set(always))


def _inside(root: str, rel: str) -> str | None:
    """root/rel if rel names something inside root without `..`, an absolute path or a
    symbolic link on the way (a record from someone else's folder must not reach outside)."""
    rel = rel.rstrip("/")
    if not rel or rel.startswith("/") or any(p in ("", ".", "..") for p in rel.split("/")):
        return None
    real = os.path.realpath(root)
    p = os.path.join(root, *rel.split("/"))
    if os.path.realpath(os.path.dirname(p)) != os.path.join(real, *rel.split("/")[:-1]).rstrip(os.sep):
        return None
    return p


def remove_written(path: str, info: dict | None, own_names=cellmig_named) -> list[str]:
    """Remove what the run (or fit) recorded in `info` wrote into `path`, and the files of
    the names only it writes (`own_names`); then each directory it created (for a record
    without `written`: fields/ and checkpoints/) once empty. Returns what was removed."""
    info = info or {}
    recorded = [e for e in (info.get(KEY) or []) if isinstance(e, str)]
    dirs = {e for e in recorded if e.endswith("/")} if KEY in info else {"fields/", "checkpoints/"}
    # a record is believed only as far as `written` could have made it: a file of cellmig's
    # names, or one in a directory the run created other than fields/ and checkpoints/, where
    # cellmig's own files bear its names (an edited or shared run.json naming a user's file,
    # or one dropped there after the run, does not make it removable)
    ours = lambda rel: own_names(rel) or any(rel.startswith(d) and d[:-1] not in RUN_DIRS for d in dirs)
    entries = {e for e in recorded if ours(e)} | {e for e in snapshot(path) if not e.endswith("/") and own_names(e)}
    removed = []
    for rel in sorted(e for e in entries if not e.endswith("/") and e not in KEPT):
        p = _inside(path, rel)
        if p is not None and os.path.lexists(p) and (os.path.islink(p) or not os.path.isdir(p)):
            os.remove(p)
            removed.append(rel)
    for rel in sorted(dirs, key=lambda d: -d.count("/")):
        p = _inside(path, rel)
        if p is not None and os.path.isdir(p) and not os.path.islink(p) and not os.listdir(p):
            os.rmdir(p)
            removed.append(rel)
    return removed


RUN_DIRS = ("fields", "checkpoints")

# run.json's list of the files a run's config viewers (solver.petsc_options) wrote
VIEWERS_KEY = "viewer_files"


def viewer_files_left(path: str, info: dict | None) -> list[str]:
    """The replaced run's viewer files (`info`: its run.json) still in `path`: remove_written
    leaves them (they bear no cellmig name), and the run replacing it may write them again.
    Only the names the record lists both as written and as viewer files, inside the folder
    and not through a link."""
    info = info or {}
    written_ = set(e for e in info.get(KEY) or [] if isinstance(e, str))
    out = []
    for rel in info.get(VIEWERS_KEY) or []:
        p = _inside(path, rel) if isinstance(rel, str) and rel in written_ else None
        if p is not None and os.path.isfile(p) and not os.path.islink(p):
            out.append(rel)
    return sorted(out)


def collision(path: str, names=cellmig_named, dirs=RUN_DIRS) -> str | None:
    """A file in `path` that cellmig did not write but would overwrite (or append to), or a
    file where it makes one of its directories `dirs`; a user's own directory of that name
    is written beside (its files are not cellmig's names)."""
    for e in sorted(snapshot(path)):
        name = e.rstrip("/")
        if name in dirs:
            p = os.path.join(path, name)
            if os.path.islink(p) or not os.path.isdir(p):
                return name
        elif not e.endswith("/") and names(e):
            return e
    return None


def symlink(path: str, names=cellmig_named, dirs=RUN_DIRS) -> str | None:
    """A symbolic link in `path` where a command writes: the lock file, a name it writes
    (`names`), one of its directories (`dirs`) or a name it writes inside one. Writing
    through it would write (or, replacing a run, remove) outside the folder, in whatever
    it points to. The folder itself may be a link (an -o on scratch): only what is inside."""
    try:
        top = os.listdir(path)
    except (FileNotFoundError, NotADirectoryError):
        return None
    for n in sorted(top):
        if (n == LOCK or n in dirs or names(n)) and os.path.islink(os.path.join(path, n)):
            return n
    for d in dirs:
        inside = os.path.join(path, d)
        if d in top and os.path.isdir(inside):
            for n in sorted(os.listdir(inside)):
                if names(f"{d}/{n}") and os.path.islink(os.path.join(inside, n)):
                    return f"{d}/{n}"
    return None


def _link_refusal(path: str, hit: str, kind: str) -> str:
    return (f"{path}/{hit} is a symbolic link (to {os.readlink(os.path.join(path, hit))}): a {kind} writes there and "
            "would write outside the folder through it; remove the link or choose another folder")


# -- what a folder holds ------------------------------------------------------------------------

@dataclass
class Found:
    kind: str                  # "none" (absent or empty), "run", "fit", "sweep", "file", "other"
    info: dict = field(default_factory=dict)
    example: str | None = None  # for "other": a name in the folder that is not cellmig's

    @property
    def status(self):
        return self.info.get("status")


def _record(path: str, name: str) -> dict | None:
    try:
        with open(os.path.join(path, name)) as fh:
            d = json.load(fh)
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) else None


def inspect(path: str) -> Found:
    if not os.path.isdir(path):
        return Found("file" if os.path.lexists(path) else "none")
    names = sorted(n for n in os.listdir(path) if n != LOCK)
    if not names:
        return Found("none")
    run = _record(path, "run.json") if "run.json" in names else None
    if run is not None and "cellmig" in run and "status" in run:
        return Found("run", run)
    fit = _record(path, "fit.json") if "fit.json" in names else None
    if fit is not None and "status" in fit:
        return Found("fit", fit)
    sweep = _record(path, SWEEP_RECORD) if SWEEP_RECORD in names else None
    if sweep is not None and "config" in sweep:
        return Found("sweep", sweep)
    if _is_sweep(path, names):
        return Found("sweep", _points_config(path, names))
    files = sorted(e for e in snapshot(path) if not e.endswith("/"))
    return Found("other", example=(files or names)[0])


def _is_sweep(path: str, names: list[str]) -> bool:
    """A sweep's summary.csv (files beside it are someone's, as beside a run), or before
    the first is written only run folders (or folders a point has not yet written)."""
    if "summary.csv" in names:
        try:
            with open(os.path.join(path, "summary.csv")) as fh:
                if fh.readline().startswith("point,"):
                    return True
        except (OSError, UnicodeDecodeError):
            pass
    points = 0
    for n in names:
        p = os.path.join(path, n)
        if n in SWEEP_NAMES:
            continue
        if not os.path.isdir(p) or os.path.islink(p):
            return False
        inner = inspect(p)
        if inner.kind not in ("run", "none"):
            return False
        points += inner.kind == "run"
    return points > 0


KILLED = "ended without a word (SIGKILL, power loss, OOM): no final status was written"


def mark_killed(segments: list) -> list:
    """A run's segments (run.json `segments`), those that still say `running` marked killed:
    called by the holder of the folder's lock, so no process is writing them and each ended
    without writing its status."""
    return [{**s, "status": "killed", "reason": KILLED} if s.get("status") == "running" else s for s in segments]


def _points_config(path: str, names: list[str]) -> dict:
    """The owner of a sweep folder without its record (written before there was one): the
    config file its points' run.json name, if one does; else {} (unknown)."""
    for n in names:
        info = _record(os.path.join(path, n), "run.json") if not os.path.islink(os.path.join(path, n)) else None
        if info is not None and isinstance(info.get("config"), str):
            return {"config": info["config"]}
    return {}


def write_sweep_record(path: str, config: str | None, command) -> None:
    """The sweep folder's record (SWEEP_RECORD): which config file its points belong to."""
    from cellmig import __version__
    rec = {"cellmig": __version__, "kind": "sweep", "config": config,
           "command": " ".join(["cellmig", *map(str, command[1:])]), "since": now()}
    tmp = os.path.join(path, SWEEP_RECORD + ".tmp")
    with open(tmp, "w") as fh:
        json.dump(rec, fh, indent=1)
    os.replace(tmp, os.path.join(path, SWEEP_RECORD))


# -- which process holds a folder ---------------------------------------------------------------

class Lock:
    """The flock on a folder's LOCK file, held until release() or the process's end."""

    def __init__(self, fd: int | None, path: str, warning: str | None = None):
        self.fd, self.path, self.warning = fd, path, warning

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            os.ftruncate(self.fd, 0)     # the holder's name goes with the hold
        except OSError:
            pass
        os.close(self.fd)
        self.fd = None

    def __del__(self):      # a holder that forgets it (or an error path) lets go with the object
        self.release()


def now() -> str:
    """The time now in UTC, to the second: how run.json, fit.json and the lock say when."""
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def lock(path: str, command) -> Lock:
    """Create `path` if need be and take its lock, or raise FolderBusy (with the holder)."""
    os.makedirs(path, exist_ok=True)
    p = os.path.join(path, LOCK)
    fd = os.open(p, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _holder(fd)
        os.close(fd)
        raise FolderBusy(holder_text(holder))
    except OSError as exc:     # a file system without locks (some network ones): go on, unguarded
        return Lock(fd, p, warning=f"{path} cannot be locked ({exc.strerror or exc}): a second cellmig process "
                                   "writing it at the same time would not be refused")
    # the command as typed (argv[0] is python's path to cellmig/cli.py or the cellmig script)
    me = {"pid": os.getpid(), "host": socket.gethostname(), "command": " ".join(["cellmig", *map(str, command[1:])]),
          "since": now()}
    os.ftruncate(fd, 0)
    os.pwrite(fd, json.dumps(me).encode(), 0)
    return Lock(fd, p)


def _holder(fd: int) -> dict:
    """The holder's own record; it writes it just after taking the lock, so wait a moment."""
    for _ in range(20):
        try:
            d = json.loads(os.pread(fd, 65536, 0).decode() or "null")
            if isinstance(d, dict):
                return d
        except (OSError, ValueError):
            pass
        time.sleep(0.05)
    return {}


def holder_text(h: dict) -> str:
    if not h:
        return "another cellmig process (it has not yet written its name)"
    text = f"pid {h.get('pid')} on {h.get('host')} (`{h.get('command')}`, since {h.get('since')})"
    if h.get("host") == socket.gethostname() and isinstance(h.get("pid"), int) and not _alive(h["pid"]):
        text += "; that process has ended, a process it started still holds the folder"
    return text


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        pass
    return True


# -- may a command write here -------------------------------------------------------------------

def shown_config(path) -> str:
    if path is None:
        return "the default scene"
    rel = os.path.relpath(path)
    return rel if not rel.startswith("..") else path


def _of(info: dict) -> str:
    return f" of {shown_config(info['config'])}" if "config" in info else ""


REPLACE = "only the files cellmig wrote there are removed"


def _run_refusal(shown: str, found: Found) -> str | None:
    """Why a new run may not replace the run in `shown` without --force (None: it may)."""
    st, of = found.status, _of(found.info)
    if st == "failed":
        return None
    if st in ("running", "killed"):     # the caller holds the lock: no process is writing it
        return (f"{shown} holds a run{of} that ended without a word (run.json has no final status and no process "
                f"holds the folder: SIGKILL, power loss, OOM); `cellmig restart {shown}` continues it from its last "
                f"checkpoint, or --force replaces it ({REPLACE})")
    if st == "interrupted":
        return (f"{shown} holds an interrupted run{of}; `cellmig restart {shown}` continues it, or choose another "
                f"-o, or --force to replace it ({REPLACE})")
    return f"{shown} holds a {st or 'cellmig'} run{of}; choose another -o, or --force to replace it ({REPLACE})"


def _fit_refusal(shown: str, found: Found) -> str | None:
    st, of = str(found.status), _of(found.info)
    if st == "failed":
        return None
    if st == "running":
        return (f"{shown} holds an interrupted fit{of}: it ended without a word (fit.json still says running and no "
                f"process holds the folder: SIGKILL, power loss, OOM); its runs so far are in fit.json; choose "
                f"another -o, or --force to replace it ({REPLACE})")
    if st == "interrupted":
        return f"{shown} holds an interrupted fit{of}; choose another -o, or --force to replace it ({REPLACE})"
    return f"{shown} holds a finished fit{of} ({st}); choose another -o, or --force to replace it ({REPLACE})"


def _foreign(shown: str, found: Found, kind: str) -> str:
    if found.kind == "file":
        return f"{shown} is a file, not a folder; choose another -o"
    what = {"run": "a cellmig run", "fit": "a cellmig fit", "sweep": "a cellmig sweep"}.get(found.kind)
    if what:
        return (f"{shown} holds {what}, not a {kind}; choose another -o, or --force to write beside it: nothing "
                "of it is removed")
    return (f"{shown} holds files cellmig did not write (e.g. {found.example}); choose another -o, or --force to "
            "write beside them: nothing of theirs is removed")


def _sweep_decision(shown: str, found: Found, config, force) -> tuple[str | None, str | None]:
    """A sweep of `config` into a sweep folder: its own (or one whose config is unknown) is
    taken, the sweep deciding point by point (sweep.point_status); another config's only
    with --force, since its points that differ would be rerun and their runs replaced."""
    owner = found.info.get("config")
    if owner is None or config is None or owner == config:
        return None, None
    if not force:
        return (f"{shown} holds a sweep of {shown_config(owner)}, not of {shown_config(config)}; choose another -o, "
                f"or --force to sweep into it (a point of the same name whose config differs is then rerun: "
                f"{REPLACE})"), None
    return None, (f"{shown}: sweeping {shown_config(config)} into the sweep of {shown_config(owner)} (--force): a "
                  f"point of the same name whose config differs is rerun ({REPLACE})")


def decide(shown: str, found: Found, kind: str, force=False, replace=False,
           config=None) -> tuple[str | None, str | None]:
    """(refusal, note) for a `kind` ("run", "fit", "sweep") about to write into a folder
    holding `found`; the caller holds its lock. A note says what is done (to the log).
    `config`: the command's config file (a sweep's is checked against its folder's)."""
    if found.kind == "none":
        return None, None
    if found.kind != kind:
        if found.kind == "file" or not force:
            return _foreign(shown, found, kind), None
        return None, f"{shown}: writing beside files cellmig did not write (--force); nothing of theirs is removed"
    if kind == "sweep":
        return _sweep_decision(shown, found, config, force)
    why = (_run_refusal if kind == "run" else _fit_refusal)(shown, found)
    if why is None:
        return None, f"replacing the failed {kind} in {shown} ({found.info.get('reason') or 'no reason recorded'})"
    if force or replace:
        return None, f"replacing the {found.status} {kind} in {shown} ({'--force' if force else 'rerun'}; {REPLACE})"
    return why, None


def _acceptable_default(found: Found, kind: str, config) -> str | None:
    """Why a default folder is not taken (None: it is): only an empty one, or a failed run
    of the same config file, is written without being asked."""
    if found.kind == "none":
        return None
    if found.kind != kind:
        return "holds files cellmig did not write" if found.kind in ("other", "file") else f"holds a cellmig {found.kind}"
    if kind == "sweep":     # its own config's sweep is continued; one whose config is unknown too (older cellmig)
        return None if found.info.get("config") in (None, config) else f"holds a sweep{_of(found.info)}"
    if found.status == "failed" and found.info.get("config", False) == config:
        return None
    st = found.status
    st = "an interrupted" if st in ("interrupted", "running", "killed") else f"a {st}" if isinstance(st, str) else "a"
    return f"holds {st} {kind}{_of(found.info)}"


@dataclass
class Claim:
    path: str                         # the folder, as the user would type it
    lock: Lock | None = None
    note: str | None = None           # for the log: what was found and is done
    said: str | None = None           # for the terminal: a default folder that was not taken
    found: Found = field(default_factory=lambda: Found("none"))


def claim(path: str, kind: str, command, force=False, replace=False, config=None, auto=False,
          collides=None) -> Claim:
    """Lock `path` for a `kind` ("run", "restart", "fit", "sweep") and decide, under the
    lock, whether it may write there; `auto`: `path` is the default folder, and the next free
    `path-2`, `path-3`, ... is taken instead of refusing. Raises FolderRefused or FolderBusy
    before anything is written (but the lock file in a cellmig folder or an absent one).
    `collides`: the names a `kind` writes, which a file not its own must not bear."""
    if collides is None:
        collides = (lambda rel: rel in SWEEP_NAMES) if kind == "sweep" else cellmig_named
    dirs = RUN_DIRS if kind in ("run", "restart") else ()
    if auto:
        return _claim_default(path, kind, command, config, collides, dirs)
    first = inspect(path)
    if kind != "restart" and first.kind in ("other", "file") and not force:
        raise FolderRefused(_foreign(path, first, kind))     # nothing written into someone else's folder
    hit = symlink(path, collides, dirs)       # even --force: the link's target is not in the folder
    if hit is not None:
        raise FolderRefused(_link_refusal(path, hit, kind))
    try:
        held = lock(path, command)
    except FolderBusy as exc:
        raise FolderBusy(f"{path} is in use by {exc}; wait for it to end, or choose another folder") from None
    try:
        found = inspect(path)
        hit = symlink(path, collides, dirs)   # again under the lock: made meanwhile
        if hit is not None:
            raise FolderRefused(_link_refusal(path, hit, kind))
        if kind == "restart":
            return Claim(path, held, None, None, found)
        why, note = decide(path, found, kind, force, replace, config=config)
        if why is None and found.kind != kind and found.kind != "none":
            hit = collision(path, collides, dirs)
            if hit is not None:
                why = (f"{path}/{hit} was not written by cellmig and a {kind} would overwrite it; move it or choose "
                       "another -o")
        if why is not None:
            raise FolderRefused(why)
    except BaseException:
        held.release()
        raise
    return Claim(path, held, note, None, found)


def _claim_default(path: str, kind: str, command, config, collides, dirs) -> Claim:
    first_why = None
    for n in range(1, 10000):
        cand = path if n == 1 else f"{path}-{n}"
        why = _acceptable_default(inspect(cand), kind, config)
        if why is None and symlink(cand, collides, dirs) is not None:
            why = f"holds a symbolic link {symlink(cand, collides, dirs)}"
        if why is None:
            try:
                held = lock(cand, command)
            except FolderBusy as exc:
                why = f"is in use by {exc}"
            else:
                found = inspect(cand)
                why = _acceptable_default(found, kind, config)
                if why is None and symlink(cand, collides, dirs) is not None:    # made meanwhile
                    why = f"holds a symbolic link {symlink(cand, collides, dirs)}"
                if why is None:
                    note = (f"replacing the failed {kind} in {cand} ({found.info.get('reason') or 'no reason recorded'})"
                            if found.kind == kind and found.status == "failed" else None)
                    said = f"{path} {first_why}; writing {cand}" if first_why else None
                    return Claim(cand, held, note, said, found)
                held.release()
        first_why = first_why or why
    raise FolderRefused(f"{path}: no free folder {path}-2 ... {path}-9999; choose one with -o")


class ClaimFailed(Exception):
    """Something other than a refusal or an unwritable folder went wrong while rank 0 examined
    or prepared the folder (exit status 1): every rank raises it with rank 0's message."""


def claim_everywhere(comm, path: str, kind: str, command, prepare=None, **kw) -> Claim:
    """claim() on rank 0, its outcome on every rank (the lock only on rank 0): every rank
    raises the same FolderRefused (FolderBusy), PermissionError where the folder cannot be
    written, or ClaimFailed for any other error on rank 0, never leaving the others waiting.
    `prepare(claim)`: run on rank 0 under the lock before the outcome is shared (e.g. removing
    an old fit's files), so that its errors reach every rank too."""
    out = err = None
    if comm.Get_rank() == 0:
        try:
            out = claim(path, kind, command, **kw)
            if prepare is not None:
                try:
                    prepare(out)
                except BaseException:
                    if out.lock is not None:
                        out.lock.release()
                    raise
        except FolderRefused as exc:
            err = ("busy" if isinstance(exc, FolderBusy) else "refused", str(exc))
        except OSError as exc:
            err = ("oserror", f"cannot write to the {kind if kind != 'restart' else 'run'} folder "
                              f"{os.path.abspath(path)}: {exc.strerror or exc}")
        except Exception as exc:    # e.g. a RecursionError in a deep folder: the other ranks wait in bcast
            err = ("failed", f"cannot use the {kind if kind != 'restart' else 'run'} folder {path}: "
                             f"{type(exc).__name__}: {exc}")
    err = comm.bcast(err, root=0) if comm.Get_size() > 1 else err
    if err:
        cls = {"busy": FolderBusy, "refused": FolderRefused, "oserror": PermissionError, "failed": ClaimFailed}[err[0]]
        raise cls(err[1])
    if comm.Get_size() > 1:
        shared = comm.bcast((out.path, out.note, out.said) if out else None, root=0)
        if out is None:
            out = Claim(path=shared[0], note=shared[1], said=shared[2])
    return out


def claim_or_exit(comm, path: str, kind: str, command, **kw) -> Claim | int:
    """claim_everywhere(), or the exit status after its one line `error: ...` on rank 0's
    stderr: 2 for a refusal (the folder is someone else's, in use, or finished), 1 where the
    folder cannot be written or examined."""
    try:
        return claim_everywhere(comm, path, kind, command, **kw)
    except (FolderRefused, PermissionError, ClaimFailed) as exc:
        if comm.Get_rank() == 0:
            try:
                print(f"error: {exc}", file=sys.stderr, flush=True)
            except BrokenPipeError:
                pass
        return 2 if isinstance(exc, FolderRefused) else 1
