"""Writing benchmark results: JSON-ready values and a results file that keeps its other modes.

No cellmig or PETSc import: peers' own venvs may import it too.
"""
from __future__ import annotations

import json
import os

import numpy as np


def plain(o, drop_private: bool = False):
    """o with numpy arrays and scalars as lists and floats, dict keys as strings (and, with
    drop_private, the keys starting with "_" left out: a study's working data)."""
    if isinstance(o, dict):
        return {str(k): plain(v, drop_private) for k, v in o.items() if not (drop_private and str(k).startswith("_"))}
    if isinstance(o, (list, tuple)):
        return [plain(v, drop_private) for v in o]
    if isinstance(o, np.ndarray):
        return plain(o.tolist(), drop_private)
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    return o


def median_time(fn, repeat: int) -> float:
    """Median wall time of `repeat` calls of fn() (machines are shared and noisy)."""
    import time
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def store_result(path: str, key: str, result: dict) -> None:
    """result under `key` ("quick" or "full") in the JSON file `path`, its other keys kept."""
    store = {}
    if os.path.exists(path):
        try:
            with open(path) as fh:
                store = json.load(fh)
        except ValueError:
            store = {}
    store[key] = result
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as fh:
        json.dump(store, fh, indent=2)
