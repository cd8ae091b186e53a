"""The names of the files cellmig keeps in run, fit and sweep folders.

cellmig/app/folders.py decides from them what a command may replace or remove; a config's
PETSc viewer may not write any of them (`reserved`, checked when a config is validated).
"""
from __future__ import annotations

import os
import re

LOCK = ".cellmig.lock"

# what a run writes at its folder's top level under fixed names
RUN_NAMES = ("run.json", "config.resolved.yaml", "fields.pvd", "history.csv", "profile.csv", "final_cells.npz",
             "expansion.png", "profile.png", "monolayer.png", "shape.png", "petsc_log_view.txt")
KEPT = ("run.log",)    # appended to by every run in the folder, so it tells the folder's whole story
_TOP = re.compile("(" + "|".join(re.escape(n) for n in RUN_NAMES) + r")(\.tmp|\.rank\d+)?$")
_INSIDE = {"fields": re.compile(r"fields_\d{6}(_\d+)?\.(vtu|pvtu)(\.tmp)?$"),
           "checkpoints": re.compile(r"last\.(h5|npz)(\.tmp|\.tmp\.npz)?$")}
# what a fit writes into its folder (besides best_run/, a run folder of its own)
FIT_NAMES = ("fit.json", "fit.json.tmp", "fit.png")
# a sweep's record: which config file the sweep folder belongs to (its points are that config's)
SWEEP_RECORD = "sweep.json"
SWEEP_NAMES = ("summary.csv", "summary.csv.tmp", "profiles.png", SWEEP_RECORD, SWEEP_RECORD + ".tmp")


def cellmig_named(rel: str) -> bool:
    """Whether `rel` (relative to a run folder) is one of the names only a run writes."""
    parts = rel.split("/")
    if len(parts) == 1:
        return bool(_TOP.match(parts[0])) or parts[0] in KEPT
    return len(parts) == 2 and parts[0] in _INSIDE and bool(_INSIDE[parts[0]].match(parts[1]))


def reserved(rel: str) -> bool:
    """Whether `rel` (relative to a run folder) names one of the files or folders cellmig keeps
    there (a run's, a fit's, a sweep's, the lock): a config's PETSc viewer
    may not write it."""
    rel = os.path.normpath(rel).replace(os.sep, "/")
    return (cellmig_named(rel) or rel in (LOCK, *FIT_NAMES, *SWEEP_NAMES)
            or rel in ("fields", "checkpoints", "best_run"))
