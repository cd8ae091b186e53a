"""Running what cellmig/accuracy plans: sampled runs, the companions (here, or on the early
worker: executor.EarlyWorker), the choice's rounds and the estimate after a run.

`cellmig run` with a target: choose (rounds of companions) → run → estimate, where the run
itself is the estimate's main run (RunSampler). With an early worker, on an interval, the
choice's first candidate is run at once while the worker runs its companions
(`speculate`); after the run the choice is made (`Speculation.confirm`) and, where it is
another discretisation, the runner runs that one (docs/accuracy.md, "Where the companions run").
"""
from __future__ import annotations

import contextlib
import copy
import math
import time
from dataclasses import dataclass

import numpy as np

from cellmig import accuracy
from cellmig.accuracy import DEFAULT_SAMPLES, Failed, companion_key
from cellmig.config.settings import settings

# this process's figures, in units of `weight`, counted in its share beside a speculative run
FIGURES_WEIGHT = 50.0
# the wait for a companion of the worker's: this process's own seconds per unit of weight
# × WAIT_FACTOR, + WAIT_SLACK (the worker's first companion also starts PETSc there)
WAIT_FACTOR = 4.0
WAIT_SLACK = 2.0


class RunSampler:
    """The reported quantities of a run at the report times k·t_end/samples and its final
    midline profile, taken from the run as it steps (an on_step hook): the run with outputs
    is then also the estimate's main run. `result` is None when the run's steps did not
    land on every report time (a step that does not divide the report interval, a
    restarted run): the estimate then samples a run of its own."""

    def __init__(self, sim, t_end: float, samples: int = DEFAULT_SAMPLES):
        self.t_end = float(t_end)
        self.marks = [self.t_end * k / samples for k in range(1, samples + 1)]
        self.rows = []
        self.fresh = sim.step == 0
        lo, hi = sim.reference_box
        self.lo, self.hi, self.c0 = lo[0], hi[0], 0.5 * (lo[0] + hi[0])

    def take(self, s, step, t, *_):
        if self.fresh and any(abs(t - m) <= 1e-9 * self.t_end for m in self.marks):
            sm = s.summary()
            self.rows.append([t, sm["x_min"] - self.lo, sm["x_max"] - self.hi, sm["x_centroid"] - self.c0,
                              sm["sigma_xx_max"]])

    def result(self, sim, comm, wall: float, steps: int, profile_points: int = 201) -> dict | None:
        if not self.fresh or len(self.rows) != len(self.marks):
            return None
        from cellmig.model import diagnostics
        prof = diagnostics.profile(sim, sim.local_solution(), points=comparison_points(sim, profile_points))
        prof = comm.bcast(None if prof is None else np.asarray(prof), root=0)
        r = np.asarray(self.rows, float)
        out = {"t": r[:, 0], "wall": wall, "unknowns": sim.layout.nglobal, "steps": steps}
        for k, name in enumerate(accuracy.SERIES):
            out[name] = r[:, k + 1]
        out["profile_X"] = prof[:, 1]
        out["profile_sigma_xx"] = prof[:, 2]
        out["profile_u_x"] = prof[:, 4]
        return out


def sample(cfg: dict, comm, samples: int = DEFAULT_SAMPLES, profile_points: int = 201) -> dict:
    """Run the scene without outputs; the reported quantities at the report times and the
    final midline profile (on every rank: gathered from rank 0)."""
    from cellmig.model.simulation import Simulation
    cfg = copy.deepcopy(cfg)
    sim = Simulation(cfg, None, comm)
    taker = RunSampler(sim, float(cfg["time"]["end"]), samples)
    t0 = time.perf_counter()
    try:
        info = sim.run(on_step=taker.take, stops=taker.marks[:-1])
        out = taker.result(sim, comm, 0.0, info["steps"], profile_points)
    finally:
        wall = time.perf_counter() - t0
        sim.destroy()
    out["wall"] = wall
    return out


def sample_in_worker(cfg: dict, samples: int) -> dict:
    """`sample` in the early worker (its own MPI process): the config's plugins first."""
    from mpi4py import MPI
    from cellmig.config import import_plugins
    # the parent's load_config let them through (installed, or --allow-plugin): the same here
    import_plugins(cfg.get("plugins") or [], {}, "plugins", trusted=True)
    return sample(cfg, MPI.COMM_WORLD, samples)


def comparison_points(sim, n: int) -> np.ndarray:
    """Midline points at which every mesh of a comparison is sampled alike: an irrational
    offset keeps them off the nodes and faces of every mesh (σ_xx of P1 jumps there)."""
    from cellmig.physics.reductions import Reduction
    # the base class's midline (a reduction may sample its profile elsewhere), x moved off the nodes
    P = Reduction.profile_points(sim.parts.reduction, sim.mesh, sim.layout, n)
    lo, hi = sim.reference_box
    phi = (3.0 - math.sqrt(5.0)) / 2.0
    P[:, 0] = lo[0] + (hi[0] - lo[0]) * (np.arange(n) + phi) / n
    return P


def weight(cfg: dict) -> float:
    """A run's relative work, for sharing companions out: its steps × (1 + cells / 200)
    (a 1D step's work is mostly a fixed overhead; in 2D/3D the cells dominate)."""
    t = cfg["time"]
    steps = float(t["end"]) / float(t.get("dt") or t["end"])
    cells = cfg.get("domain", {}).get("cells")
    n = math.prod(cells) if isinstance(cells, (list, tuple)) else float(cells or 1)
    return steps * (1.0 + n / 200.0)


class Companions:
    """The sampled runs of this process's estimates, by companion_key (a failed one as
    accuracy.Failed): made here, or by `worker` (an executor.EarlyWorker, one process only).
    Whatever goes wrong with the worker (it died, timed out, raised), this process runs that
    companion itself: the worker can cost time, never change an answer."""

    def __init__(self, comm, worker=None):
        self.comm = comm
        self.worker = worker if comm.Get_size() == 1 else None
        self.runs: dict = {}
        self.handed: dict = {}          # key -> (future, weight) of a companion the worker runs
        self.queue: list = []           # companions this process runs first while the worker computes
        self.in_worker = 0              # companions the worker ran that were used
        self.here = [0.0, 0.0]          # weight and seconds of the runs made here

    def usable(self) -> bool:
        """Whether a worker is there to take companions."""
        return self.worker is not None and not self.worker.broken

    def share(self, cfgs: list, samples: int, busy: float = 0.0) -> None:
        """Give the worker the last of `cfgs` (the estimate's order), up to about half of
        their weight and `busy` (what this process does first); the rest are run here."""
        if not self.usable():
            return
        todo = [c for c in cfgs if companion_key(c) not in self.runs and companion_key(c) not in self.handed]
        total = sum(weight(c) for c in todo) + busy
        handed_weight = 0.0
        while todo and handed_weight + 0.5 * weight(todo[-1]) < 0.5 * total:
            future = self.worker.submit(sample_in_worker, todo[-1], samples)
            if future is None:          # the worker is gone: the rest are run here
                break
            c = todo.pop()
            self.handed[companion_key(c)] = (future, weight(c))
            handed_weight += weight(c)
        self.queue = todo

    def fetch(self, cfgs: list, samples: int) -> None:
        for c in cfgs:
            self.get(c, samples)

    def get(self, cfg: dict, samples: int):
        """The companion's sample (or Failed): known, the worker's, or run here."""
        key = companion_key(cfg)
        if key in self.runs:
            return self.runs[key]
        if key in self.handed and self.usable():
            while self.queue:          # this process's own share first (asked for earlier)
                c = self.queue.pop(0)
                if companion_key(c) not in self.runs:
                    self._run_here(c, samples)
            limit = self._wait_limit(key)
            got = self.worker.result(self.handed.pop(key)[0], limit)
            if got is not None:
                self.in_worker += 1
                self.runs[key] = got
                return got
        self.handed.pop(key, None)
        return self._run_here(cfg, samples)

    def _wait_limit(self, key: str) -> float | None:
        """Seconds to wait for the worker's `key`: the weight of what it runs up to that one
        at this process's own rate (None while nothing was timed here: as long as it takes)."""
        if self.here[0] <= 0.0:
            return None
        ahead = 0.0
        for k, (future, w) in self.handed.items():
            ahead += 0.0 if future.done() else w
            if k == key:
                break
        return WAIT_FACTOR * self.here[1] / self.here[0] * ahead + WAIT_SLACK

    def timed_here(self, cfg: dict, seconds: float) -> None:
        """A run made here (a companion, or the speculative run): its rate bounds the wait."""
        if seconds > 0.0:
            self.here[0] += weight(cfg)
            self.here[1] += seconds

    def _run_here(self, cfg: dict, samples: int):
        from cellmig.core.timestepping import StepFailure
        key = companion_key(cfg)
        t0 = time.perf_counter()
        try:
            with self.one_thread():
                self.runs[key] = sample(cfg, self.comm, samples)
        except StepFailure as exc:      # collective: every rank fails the same companion step
            self.runs[key] = Failed(str(exc))
        self.timed_here(cfg, time.perf_counter() - t0)
        return self.runs[key]

    def one_thread(self):
        """One BLAS thread here while the worker computes (two processes with two BLAS
        threads each on two cores slow each other down; docs/accuracy.md)."""
        if not self.usable() or not any(not f.done() for f, _ in self.handed.values()):
            return contextlib.nullcontext()
        try:
            from threadpoolctl import threadpool_limits
        except ImportError:                  # a tree updated without reinstalling: slower, not wrong
            return contextlib.nullcontext()
        return threadpool_limits(1)


def estimated(cfg: dict, companions: Companions, samples: int = DEFAULT_SAMPLES, main: dict | None = None,
              target: float | None = None, predict: bool = False) -> dict:
    """accuracy.estimate of the run `cfg` with its companions made (`main`: the run,
    sampled; made here as a companion where it is missing and not `predict`)."""
    t0 = time.perf_counter()
    if main is None and not predict:
        made = companions.runs.get(companion_key(cfg))
        main = made if isinstance(made, dict) else sample(cfg, companions.comm, samples)
    plan = accuracy.plan(cfg, samples)
    todo = accuracy.missing(plan, companions.runs, predict=main is None)
    companions.share(todo, samples)
    companions.fetch(todo, samples)
    # a decision on every rank alike: rank 0's (the series are reduced sums)
    finer = companions.comm.bcast(accuracy.finer_time(plan, companions.runs, main, target), root=0)
    if finer:
        companions.get(plan.half, samples)
    est = accuracy.estimate(plan, companions.runs, main, finer)
    est["seconds"] = time.perf_counter() - t0
    return est


def choose(cfg: dict, comm, target: float, given: set, samples: int = DEFAULT_SAMPLES, log=None,
           max_rounds: int = 6, companions: Companions | None = None,
           final: bool = True) -> tuple[dict, dict | None, list]:
    """The cheapest discretisation of `cfg` that meets `target` (accuracy.Choice), keeping
    every key in `given`: (config, its estimate, the rounds). The rounds run companions
    only and predict the time part; the run itself is made at the end here (`final`) or by
    the caller as the run with outputs (its estimate then reuses `companions`)."""
    companions = companions or Companions(comm)
    choice = accuracy.Choice(cfg, target, given, samples)
    rounds, est = [], None
    for k in range(max_rounds):
        est = estimated(choice.cfg, companions, samples, predict=True)
        rounds.append(choice.round_record(est, est["seconds"]))
        if log:
            log(choice.round_line(k, est))
        if choice.settled(est):
            break
        choice.advance(est)
    if final:
        est = estimated(choice.cfg, companions, samples, target=target)
    return choice.cfg, est, rounds


def _samples(cfg: dict) -> int:
    return settings(cfg).accuracy.samples


def _with_target(cfg: dict) -> bool:
    return accuracy.target_of(cfg) is not None and cfg["model"]["mechanics"]


@dataclass
class Chosen:
    """A discretisation chosen for a target, its rounds and what was said on the way;
    `rerun`: where set, the run made was a speculative candidate and this is the one to run
    (the message says so)."""
    cfg: dict
    rounds: list
    messages: list
    t_end: float
    rerun: str | None = None


def choose_for_run(cfg: dict, companions: Companions, given=frozenset()) -> Chosen | None:
    """For `cellmig run`: the discretisation meeting accuracy.target (None without one),
    keeping the keys the user `given`."""
    if not _with_target(cfg):
        return None
    given, target = set(given), accuracy.target_of(cfg)
    msgs = ["accuracy: keeping what the config gives: " + ", ".join(sorted(given))] if given else []
    out, _, rounds = choose(cfg, companions.comm, target, given, _samples(cfg), log=msgs.append,
                            companions=companions, final=False)
    msgs.append(f"accuracy: chose {accuracy.described(out)}")
    return Chosen(out, rounds, msgs, float(out["time"]["end"]))


class Speculation:
    """The choice's first candidate run as the run itself while the worker runs its
    companions: where the first round meets the target, the run and its companions take
    the time of the longer instead of their sum. `confirm` makes the choice after the run."""

    def __init__(self, user_cfg: dict, cfg: dict, companions: Companions, given=frozenset()):
        self.user_cfg, self.cfg, self.companions, self.given = user_cfg, cfg, companions, frozenset(given)
        self.chosen: Chosen | None = None
        self.messages = [f"accuracy: running the first candidate, {accuracy.described(cfg)}, while its companion "
                         "runs go on the other core; the choice is confirmed after the run"]

    def confirm(self, main: dict | None = None, failed: bool = False, seconds: float | None = None) -> Chosen:
        """The choice, its first round from the worker's companions and `main` (the run
        made, sampled); `rerun` set where it is another discretisation than the run's.
        `seconds`: how long the run took where it has no sample (it failed, or no estimate
        is asked): the run's rate bounds the wait for the worker (Companions._wait_limit)."""
        wall = float(main["wall"]) if main is not None else seconds
        if wall:
            self.companions.timed_here(self.cfg, wall)
        if main is not None and not failed:
            self.companions.runs[companion_key(self.cfg)] = main
        chosen = choose_for_run(self.user_cfg, self.companions, self.given)
        if chosen.cfg != self.cfg:
            chosen.rerun = (f"accuracy: the choice is {accuracy.described(chosen.cfg)}, not the candidate run"
                            + (" (which failed)" if failed else "") + ": running it")
        elif not failed:
            chosen.messages.append("accuracy: the run made is the one chosen")
        self.chosen = chosen
        return chosen


def speculate(cfg: dict, companions: Companions, given=frozenset()) -> Speculation | None:
    """A Speculation where the worker runs beside this process and the discretisation of an
    interval is to be chosen; else None (in 2D/3D the companions are coarser than the run
    and share the cores without it)."""
    if not _with_target(cfg) or not accuracy.one_dimensional(cfg) or not companions.usable():
        return None
    given, samples = set(given), _samples(cfg)
    first = accuracy.Choice(cfg, accuracy.target_of(cfg), given, samples).cfg
    # this process's share: the run, and its figures where it draws them
    busy = weight(first) + (FIGURES_WEIGHT if settings(cfg).output.figures else 0.0)
    companions.share(accuracy.plan(first, samples).companions(), samples, busy=busy)
    return Speculation(cfg, first, companions, given)


def report_for_run(cfg: dict, companions: Companions, t_end: float, sim, chosen: Chosen | None, log,
                   main: dict | None = None) -> dict | None:
    """After a completed run: its error estimate (with the choice's companions where it was
    made for this very run; `main`: the run itself, sampled), logged and kept for run.json."""
    if not accuracy.estimate_requested(cfg):
        return None
    target = accuracy.target_of(cfg)
    free = chosen is not None and abs(chosen.t_end - t_end) <= 1e-9 * t_end
    if free:
        run_cfg, rounds = chosen.cfg, chosen.rounds
    else:
        run_cfg, rounds = copy.deepcopy(cfg), None
        run_cfg["time"]["end"] = t_end
    est = estimated(run_cfg, companions, _samples(cfg), main=main, target=target)
    log(accuracy.summary_line(est))
    for w in accuracy.warnings_of(est, target, free):
        sim.warnings.append(w)
        log("warning: " + w)
    worker = companions.worker
    return accuracy.record(est, target, rounds, companions.in_worker, bool(worker is not None and worker.timed_out))
