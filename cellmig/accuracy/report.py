"""What a run says of its estimate: run.json's record, the log's line, the warnings."""
from __future__ import annotations

import numpy as np

LABELS = {"disp_left": "left edge", "disp_right": "right edge", "centroid": "centroid",
          "sigma_xx_max": "sigma_xx max", "profile_sigma_xx": "final sigma_xx profile", "profile_u_x": "final u_x profile"}
METHOD = ("Richardson extrapolation with observed orders from companion runs (step coarsened by 2 and "
          "4, or refined by 2 where those are pre-asymptotic or the run takes two steps per report "
          "interval, one median order; mesh at 2 dt (at dt for two steps per interval) refined "
          "and coarsened by 2 on an interval, coarsened by 2 and 4 elsewhere); total: the signed "
          "space and time parts added per report time; bound: their sizes added")


def _plain(x):
    return None if x is None or not np.isfinite(x) else float(x)


def record(est: dict, target: float | None, rounds: list | None = None, in_worker: int = 0,
           worker_timed_out: bool = False) -> dict:
    """What run.json keeps of an estimate (plain floats; NaN as None). `in_worker`: how many
    companions the second core's worker ran; `worker_timed_out`: it was given up."""
    out = {"target": target, "largest": _plain(est["largest"]), "largest_bound": _plain(est.get("largest_bound")),
           "space": _plain(est["space"]), "time": _plain(est["time"]),
           "meets_target": None if target is None or not np.isfinite(est["largest"]) else bool(est["largest"] <= target),
           "quantities": {q: {k: _plain(v) for k, v in e.items()} for q, e in est["quantities"].items()},
           "space_order": {q: _plain(v) for q, v in est["space_order"].items()},
           "time_order": {q: _plain(v) for q, v in est["time_order"].items()},
           "time_order_common": _plain(est.get("time_order_common")), "time_refined": bool(est.get("time_refined")),
           "asymptotic": est["asymptotic"], "notes": est["notes"],
           "seconds": round(est["seconds"], 3),
           "companions_in_worker": in_worker, "companion_worker_timed_out": worker_timed_out,
           "method": METHOD}
    if rounds is not None:
        out["rounds"] = rounds
    return out


def summary_line(est: dict) -> str:
    q = est["quantities"]
    edges = max(q["disp_left"]["total"], q["disp_right"]["total"])
    return (f"estimated relative error: edges {edges:.1e}, centroid {q['centroid']['total']:.1e}, "
            f"sigma_xx max {q['sigma_xx_max']['total']:.1e}, final profile "
            f"{max(q['profile_sigma_xx']['total'], q['profile_u_x']['total']):.1e} "
            f"(largest {est['largest']:.1e}: space {est['space']:.1e}, time {est['time']:.1e})")


def warnings_of(est: dict, target: float | None, free: bool = False) -> list[str]:
    """The estimate's warnings; `free`: the discretisation was chosen (not given)."""
    out = list(est["notes"])          # a part not estimated, and why
    if target is not None and np.isfinite(est["largest"]) and est["largest"] > target:
        worst = max(est["quantities"], key=lambda k: np.nan_to_num(est["quantities"][k]["total"]))
        out.append(f"the estimated error {est['largest']:.2e} ({LABELS[worst]}) exceeds the target {target:.1e}"
                   + ("" if free else ": the discretisation the config gives cannot meet it"))
    # an estimate far below the target need not be sharp: no warning for it
    bad = [LABELS[k] for k, v in est["asymptotic"].items()
           if not v and (target is None or not est["quantities"][k]["total"] < 0.1 * target)]
    if bad:
        out.append("the error estimate of " + ", ".join(bad) + " is outside the asymptotic range (the coarsened "
                   "runs do not converge at a consistent rate): it is a rough bound, refine to trust it")
    return out
