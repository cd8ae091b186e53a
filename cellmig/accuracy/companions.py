"""The companion plan: which runs of the same scene, coarser or finer, an estimate compares.

One description (`Plan`) says it all: the time triple, the space triple (finest first, the
run's own config where the run itself is a member) and the dt/2 companion that replaces a
pre-asymptotic time triple; the list of companions to run (`Plan.companions`) is derived
from the triples, in the order the estimate uses them.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

from cellmig.accuracy.orders import one_dimensional

DEFAULT_SAMPLES = 8          # report times k·t_end/8 (hourly over the paper's 8 h)


def coarsened_space(cfg: dict, factor: float) -> dict | None:
    """The config on a mesh coarser by `factor` per axis (structured shapes: their `cells`;
    generated meshes: their `cell_size`; factor 0.5 refines); None when it cannot be
    coarsened (a mesh read from a file, an axis with fewer than 2 × factor cells)."""
    out = copy.deepcopy(cfg)
    dom = out["domain"]
    if dom.get("cells") is None and dom.get("cell_size") is not None:    # a generated (gmsh) mesh
        dom["cell_size"] = float(dom["cell_size"]) * factor
        return out
    cells = dom.get("cells")
    if cells is None:
        return None
    # a count that does not divide is rounded (250 → 125 → 62): the ratio of cell sizes is
    # then not exactly 2, an error of < 1 % in the estimate for ≥ 50 cells
    if isinstance(cells, list):
        # axes with one cell carry no variation (a strip as a rectangle): left as they are
        if all(c <= 1 for c in cells) or any(1 < c < 2 * factor for c in cells):
            return None
        dom["cells"] = [round(c / factor) if c > 1 else c for c in cells]
    else:
        if cells < 2 * factor:
            return None
        dom["cells"] = round(cells / factor)
    return out


def coarsened_time(cfg: dict, factor: float) -> dict:
    out = copy.deepcopy(cfg)
    t = out["time"]
    if t.get("adaptive"):
        # a looser tolerance: the adaptive runs' global error follows the tolerance
        t["rtol"] = float(t["rtol"]) * factor
        t["atol"] = float(t["atol"]) * factor
    t["dt"] = float(t["dt"]) * factor
    return out


def companion_key(cfg: dict) -> str:
    """What tells the runs of an estimate apart (its samples are keyed by it)."""
    t = cfg["time"]
    return repr((cfg["domain"].get("cells"), cfg["domain"].get("cell_size"),
                 cfg.get("discretisation", {}).get("degree"), t.get("method"), t.get("order"), float(t["dt"]),
                 t.get("theta"), bool(t.get("adaptive")), t.get("rtol"), t.get("atol"), t.get("grading"),
                 t.get("grading_span")))


def two_per_interval(dt: float, interval: float) -> bool:
    return abs(interval / dt - 2.0) < 1e-9


def two_steps_per_interval(cfg: dict, samples: int = DEFAULT_SAMPLES) -> bool:
    """Whether the run takes two fixed steps per report interval: its 4 dt companion would
    not land on the report times, so the time triple is (dt/2, dt, 2 dt)."""
    t = cfg["time"]
    if t.get("adaptive"):
        return False
    return two_per_interval(float(t["dt"]), float(t["end"]) / samples)


@dataclass(frozen=True)
class Plan:
    """The runs an estimate of `cfg` compares (docs/accuracy.md, "The companions").

    time: the step coarsened by 2 and 4 (run, 2 dt, 4 dt); at two steps per report interval
    (`two_steps`) (dt/2, run, 2 dt), which all land on the report times. space, at 2 dt
    (at dt for two steps per interval): on an interval (`refines`) the mesh refined and
    coarsened by 2 around the run's own, elsewhere coarsened by 2 and 4 (refining a 2D/3D
    mesh costs 4–8× the unknowns); a member the discretisation cannot have is None.
    half: the dt/2 companion, taken where the coarse time triple is pre-asymptotic."""
    cfg: dict
    samples: int
    two_steps: bool
    refines: bool
    time: tuple
    space: tuple
    half: dict

    @property
    def key(self) -> str:
        return companion_key(self.cfg)

    def is_run(self, c: dict) -> bool:
        """Whether a member of a triple is the run itself."""
        return companion_key(c) == self.key

    def companions(self, with_run: bool = False) -> list[dict]:
        """The companions the estimate uses, once each, in its order (middle and coarse
        member of the time triple, its finest, then the same for space); `with_run`: the
        run itself first (a choice's round at two steps per interval makes it as a
        companion)."""
        out = {self.key: self.cfg} if with_run else {}
        for c in (*self.time[1:], self.time[0], *self.space[1:], self.space[0]):
            if c is not None and not self.is_run(c):
                out.setdefault(companion_key(c), c)
        return list(out.values())


def plan(cfg: dict, samples: int = DEFAULT_SAMPLES) -> Plan:
    t2 = coarsened_time(cfg, 2)
    two_steps = two_steps_per_interval(cfg, samples)
    time_triple = (coarsened_time(cfg, 0.5), cfg, t2) if two_steps else (cfg, t2, coarsened_time(cfg, 4))
    refines = one_dimensional(cfg)
    # at two steps per interval the space companions step as the run does: at 2 dt they
    # would take one step per report interval
    at = cfg if two_steps else t2
    space = ((coarsened_space(at, 0.5), at, coarsened_space(at, 2)) if refines
             else (at, coarsened_space(at, 2), coarsened_space(at, 4)))
    return Plan(cfg, samples, two_steps, refines, time_triple, space, coarsened_time(cfg, 0.5))
