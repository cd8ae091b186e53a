"""The error estimate's companions on the second core (accuracy_runs.Companions on an
executor.EarlyWorker): the worker changes no number, and whatever goes wrong with it (it
fails, dies, does not answer, Ctrl-C), this process runs the companion itself."""
import json
import os
import subprocess
import sys
from concurrent.futures import Future

import pytest
from conftest import run_cellmig
from mpi4py import MPI

from cellmig.accuracy import Failed, companion_key
from cellmig.app import accuracy_runs
from cellmig.app.accuracy_runs import Companions, weight

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LAUNCHER = ("OMPI_COMM_WORLD_SIZE", "OMPI_COMM_WORLD_RANK", "PMIX_RANK", "PMI_RANK", "PMI_SIZE", "HYDRA_CONTROL_FD",
            "MPI_LOCALNRANKS", "SLURM_STEP_ID")


class FakeWorker:
    """An EarlyWorker in process: its futures answer `fn(cfg)` in the order given; `fail`
    (by cells) raise; `dead` (after that many answers) and `stuck` (cells) answer None as a
    worker that died or did not answer in time does."""

    def __init__(self, fail=(), dead=None, stuck=()):
        self.fail, self.dead, self.stuck = set(fail), dead, set(stuck)
        self.handed, self.timeouts, self.answers = [], [], 0
        self.broken = self.timed_out = False

    def submit(self, fn, cfg, samples):
        self.handed.append(cfg["domain"]["cells"])
        f = Future()
        f.cfg = cfg
        return f

    def result(self, future, timeout):
        self.timeouts.append(timeout)
        cells = future.cfg["domain"]["cells"]
        if cells in self.stuck:
            assert timeout is not None, "would wait forever"
            self.broken = self.timed_out = True
            return None
        if self.dead is not None and self.answers >= self.dead:
            self.broken = True
            return None
        self.answers += 1
        return None if cells in self.fail else ("worker", value(future.cfg))


def cfg_of(cells, dt):
    return {"domain": {"cells": cells}, "time": {"end": 28800.0, "dt": dt}}


CFGS = [cfg_of(40, 1800.0), cfg_of(40, 3600.0), cfg_of(20, 1800.0), cfg_of(80, 1800.0)]


def value(cfg):
    return cfg["domain"]["cells"] * 1000 + cfg["time"]["dt"]


@pytest.fixture
def here(monkeypatch):
    """accuracy_runs.sample replaced: ("here", value), logged; cells 99 fail as a StepFailure."""
    from cellmig.core.timestepping import StepFailure
    ran = []

    def sample(cfg, comm, samples):
        ran.append(cfg["domain"]["cells"])
        if cfg["domain"]["cells"] == 99:
            raise StepFailure("step 3 failed")
        return ("here", value(cfg))
    monkeypatch.setattr(accuracy_runs, "sample", sample)
    return ran


def test_weight_counts_steps_and_cells():
    assert weight(cfg_of(40, 900.0)) == pytest.approx(32 * 1.2)
    assert weight(cfg_of([100, 10], 60.0)) == pytest.approx(480 * 6.0)


def test_without_a_worker_everything_runs_here(here):
    c = Companions(MPI.COMM_SELF)
    c.share(CFGS, 8)
    assert [c.get(x, 8) for x in CFGS] == [("here", value(x)) for x in CFGS] and c.in_worker == 0


def test_the_worker_takes_the_last_companions_up_to_half_the_weight(here):
    w = FakeWorker()
    c = Companions(MPI.COMM_SELF, w)
    c.share(CFGS, 8)
    # weights 19.2, 9.6, 17.6, 22.4 (total 68.8): the worker gets 80 and 20 cells (40.0)
    assert w.handed == [80, 20]
    got = [c.get(x, 8) for x in CFGS]
    assert [g[0] for g in got] == ["here", "here", "worker", "worker"] and c.in_worker == 2
    assert here == [40, 40]
    c.share(CFGS, 8)                               # known: nothing given again
    assert w.handed == [80, 20]


def test_while_the_worker_runs_this_process_does_its_own_share_first(here):
    c = Companions(MPI.COMM_SELF, FakeWorker())
    c.share(CFGS, 8)
    assert c.get(CFGS[3], 8) == ("worker", value(CFGS[3]))      # asked for the worker's first
    assert here == [40, 40]                                      # ... after this process's share


def test_a_companion_the_worker_fails_is_run_here(here):
    c = Companions(MPI.COMM_SELF, FakeWorker(fail={80}))
    c.share(CFGS, 8)
    got = {x["domain"]["cells"]: c.get(x, 8) for x in CFGS[2:]}
    assert got == {20: ("worker", value(CFGS[2])), 80: ("here", value(CFGS[3]))}


def test_a_worker_that_dies_costs_time_not_answers(here):
    w = FakeWorker(dead=0)
    c = Companions(MPI.COMM_SELF, w)
    c.share(CFGS, 8)
    assert [c.get(x, 8) for x in CFGS] == [("here", value(x)) for x in CFGS] and c.in_worker == 0
    c.share([cfg_of(160, 1800.0)], 8)              # a broken worker is given nothing more
    assert w.handed == [80, 20]


def test_a_stuck_worker_costs_a_bounded_wait(here):
    w = FakeWorker(stuck={80})
    c = Companions(MPI.COMM_SELF, w)
    c.share(CFGS, 8)
    got = [c.get(x, 8) for x in reversed(CFGS)]
    assert got == [("here", value(x)) for x in reversed(CFGS)]
    assert w.broken and w.timed_out and c.in_worker == 0
    # bounded by this process's own rate: its two companions took microseconds
    assert w.timeouts == [pytest.approx(accuracy_runs.WAIT_SLACK, abs=0.5)]


def test_a_failed_speculative_run_still_bounds_the_wait_for_a_stuck_worker(here, monkeypatch):
    """A speculative run that failed has no sample; its own time still sets this process's
    rate, so a worker that never answers is waited for a bounded time, not forever."""
    spec_cfg = dict(cfg_of(40, 1800.0), discretisation={"degree": 1})
    spec_cfg["time"].update(method="beuler", adaptive=False)
    w = FakeWorker(stuck={80})
    c = Companions(MPI.COMM_SELF, w)
    c.share(CFGS, 8, busy=weight(spec_cfg))

    def choose_for_run(cfg, companions, given):      # the choice asks for the worker's companion
        return accuracy_runs.Chosen(cfg, [], [], 28800.0) if companions.get(CFGS[3], 8) else None
    monkeypatch.setattr(accuracy_runs, "choose_for_run", choose_for_run)
    accuracy_runs.Speculation(spec_cfg, spec_cfg, c).confirm(failed=True, seconds=0.5)
    assert w.timed_out and w.timeouts and w.timeouts[0] is not None
    assert c.get(CFGS[3], 8) == ("here", value(CFGS[3]))


def test_a_failed_companion_is_recorded_once(here):
    c = Companions(MPI.COMM_SELF)
    bad = cfg_of(99, 1800.0)
    assert c.get(bad, 8) == Failed("step 3 failed") and c.get(bad, 8) == Failed("step 3 failed")
    assert here == [99] and isinstance(c.runs[companion_key(bad)], Failed)


@pytest.mark.parametrize("sets, rechosen", [
    ([], False),                                               # the first candidate is the choice
    (["accuracy.target=1e-2"], False),     # two steps per report interval: the run is the rounds' companion
    (["discretisation.degree=1", "accuracy.target=1e-2"], True),  # three rounds: the run is made again
])
def test_runs_with_and_without_the_worker_are_the_same(tmp_path, sets, rechosen):
    """End to end: `cellmig run` forks the worker, runs the choice's first candidate beside its
    companions and confirms it after, or makes the chosen run again; the history and every
    number of the estimate are those of the run without the worker (bit for bit)."""
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    for k in LAUNCHER:
        env.pop(k, None)
    out, hist, logs = {}, {}, {}
    for w in ("0", "1"):
        d = tmp_path / f"w{w}"
        args = ["--set", "time.end=2 h", "--set", "output.fields=false", "--set", "output.figures=false"]
        args += [x for kv in sets for x in ("--set", kv)]
        r = run_cellmig("run", "-o", d, "-q", *args, env=dict(env, CELLMIG_COMPANION_WORKER=w))
        assert r.returncode == 0, r.stdout + r.stderr
        out[w] = json.loads((d / "run.json").read_text())["error_estimate"]
        hist[w] = (d / "history.csv").read_text()
        logs[w] = (d / "run.log").read_text()
    assert out["0"]["companions_in_worker"] == 0
    if len(os.sched_getaffinity(0)) >= 2:
        assert out["1"]["companions_in_worker"] >= 1
        assert "running the first candidate" in logs["1"]
        assert ("not the candidate run: running it" in logs["1"]) == rechosen
        assert ("the run made is the one chosen" in logs["1"]) != rechosen
    assert len(out["0"]["rounds"]) == (3 if rechosen else 1)
    for e in out.values():
        e.pop("companions_in_worker")
        e.pop("seconds")
        for r in e.get("rounds", []):
            r.pop("seconds")
    assert out["0"] == out["1"]
    assert hist["0"] == hist["1"]


WORKER_SCRIPT = r"""
import json, os, signal, sys, time
from cellmig import cli
from cellmig.app import executor
cli.quick_singleton_mpi()             # as the command does
executor.start_early_worker([])
w = executor.early_worker()
assert w is not None, "no worker"
pid = w.processes[0].pid
from mpi4py import MPI
from cellmig.app import accuracy_runs
mode = sys.argv[1]
c = accuracy_runs.Companions(MPI.COMM_SELF, w)
cfgs = [{"domain": {"cells": 8}, "time": {"end": 100.0, "dt": 10.0}},
        {"domain": {"cells": 8}, "time": {"end": 100.0, "dt": 20.0}, "nonsense": 1}]
accuracy_runs.sample = lambda cfg, comm, n: ("here", cfg["time"]["dt"])
if mode == "killed":
    os.kill(pid, 9)
if mode == "stuck":
    os.kill(pid, 19)                  # SIGSTOP: alive, never answering
    c.here = [1.0, 0.001]             # as if this process had timed a companion
t0 = time.monotonic()
c.share(cfgs, 8, busy=1e9)            # everything to the worker
if mode == "interrupt":
    w.submit(time.sleep, 60)
    try:
        os.killpg(0, signal.SIGINT)   # Ctrl-C at a terminal: the whole process group
        time.sleep(30)
    except KeyboardInterrupt:
        pass
    executor.stop_early_worker()
    print(json.dumps({"pid": pid, "waited": time.monotonic() - t0}))
    sys.exit(0)
got = [c.get(x, 8) for x in cfgs]
waited = time.monotonic() - t0
out = {"got": got, "pid": pid, "broken": w.broken, "in_worker": c.in_worker, "timed_out": w.timed_out,
       "waited": waited}
executor.stop_early_worker()
print(json.dumps(out))
"""


@pytest.mark.parametrize("mode", ["failing", "killed", "stuck", "interrupt"])
def test_a_real_worker_that_fails_dies_or_is_interrupted_leaves_the_answers_here(mode):
    """The forked worker: a companion it cannot run (a config that is no scene), a worker
    killed before it answers and one stopped (alive, silent) are run here; Ctrl-C ends the
    command, not the worker's answer, and no worker is left after it."""
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("the worker is used with two usable cores")
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", PYTHONPATH=ROOT)
    for k in (*LAUNCHER, "CELLMIG_COMPANION_WORKER"):
        env.pop(k, None)
    # (interrupt: the worker's 60 s task must not keep the command alive)
    r = subprocess.run([sys.executable, "-c", WORKER_SCRIPT, mode], env=env, cwd=ROOT, capture_output=True,
                       text=True, timeout=40 if mode == "interrupt" else 120, start_new_session=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert not os.path.exists(f"/proc/{out['pid']}")             # ended and reaped
    if mode == "interrupt":
        # the 60 s task was not waited for: the command's 40 s timeout above fails the test otherwise
        return
    # neither config is a scene: the worker fails them ("failing"), and they are run here
    assert out["got"] == [["here", 10.0], ["here", 20.0]] and out["in_worker"] == 0
    assert out["broken"] == (mode != "failing")
    assert out["timed_out"] == (mode == "stuck")
    # stuck: one bounded wait, then the rest without waiting (timed_out above; the wait itself is
    # bounded by the script's 120 s timeout, a hang guard, not a timing)
