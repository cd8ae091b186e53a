"""What a config may make this process do: which plugin modules it may import.

A config (or a run folder's config.resolved.yaml) may come from someone else, and importing a
module runs its code. So a module named in a config's `plugins:` is imported only if

- it belongs to an installed distribution that declares cellmig entry points (the user's own
  `pip install`: its entry points are loaded anyway), or is cellmig's own; or
- the user allowed it on the command line (`--allow-plugin NAME`, which also allows NAME's
  submodules; `cellmig check --plugin MODULE` is such a request too).

Anything else is refused before it is imported (`validate` included). The allowance is this
process's; ensemble workers get it from their parent (`allowed()` is passed to them).

cellmig's launchers also keep the current directory off `sys.path` (`drop_cwd_from_path`):
under `python -m cellmig` (and `python -m mpi4py.futures -m cellmig`) Python puts it first,
so a module beside a config would win over an installed one of the same name.
"""
from __future__ import annotations

import os
import sys
from importlib import metadata

_allowed: set[str] = set()


def allow(names) -> None:
    """Allow these modules (and their submodules) to be imported for a config."""
    _allowed.update(str(n).strip() for n in names or () if str(n).strip())


def allowed() -> tuple[str, ...]:
    """The modules the user allowed, for a worker process (`allow(allowed())` there)."""
    return tuple(sorted(_allowed))


def _covers(names, module: str) -> bool:
    return any(module == n or module.startswith(n + ".") for n in names)


def plugin_packages() -> set[str]:
    """Top-level modules of the installed distributions that declare cellmig entry points
    (their entry points' modules and their top_level.txt), and cellmig itself."""
    tops = {"cellmig"}
    for dist in metadata.distributions():
        try:
            eps = [ep for ep in dist.entry_points if ep.group.startswith("cellmig.")]
        except Exception:   # a broken distribution's metadata is no reason to fail here
            continue
        if not eps:
            continue
        tops.update(ep.value.split(":")[0].split(".")[0].strip() for ep in eps)
        try:
            listed = dist.read_text("top_level.txt") or ""
        except Exception:
            listed = ""
        tops.update(line.strip() for line in listed.splitlines() if line.strip())
    return tops


def refusal(module: str) -> str | None:
    """Why `module` may not be imported for a config (None: it may)."""
    if _covers(_allowed, module):
        return None
    if module.split(".")[0] in plugin_packages():
        return None
    return (f"{module!r} is not an installed cellmig plugin package; importing it runs its code: "
            f"pass --allow-plugin {module} if you trust it")


def drop_cwd_from_path() -> None:
    """Take the current directory (that `python -m` put first on sys.path) off sys.path,
    unless the user's PYTHONPATH names it."""
    cwd = os.path.realpath(os.getcwd())
    given = {os.path.realpath(p) for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p}
    if cwd in given:
        return
    # only the launcher's entry: an installed path that happens to be the current directory
    # (a .pth naming a checkout) stays
    if sys.path and (sys.path[0] == "" or os.path.realpath(sys.path[0]) == cwd):
        del sys.path[0]
    sys.path[:] = [p for p in sys.path if p != ""]
