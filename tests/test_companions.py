"""The error estimate's companions on the second core (cellmig/app/companions.py): the worker
changes no number, and whatever goes wrong with it, this process runs the companion itself."""
import json
import os
import subprocess
import sys

import pytest

from cellmig.app import companions
from cellmig.app.companions import Pool, cost

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class FakeWorker:
    """A worker in process: answers in the order given; `fail` keys answer not-ok, and after
    `break_after` answers it is broken (as a worker that died)."""

    def __init__(self, fn, fail=(), break_after=None, stuck=()):
        self.fn, self.fail, self.break_after, self.stuck = fn, set(fail), break_after, set(stuck)
        self.pending, self.given, self.broken, self.answers = [], [], False, 0
        self.timeouts = []                   # the timeout of each take
        self.timed_out = False

    def give(self, key, cfg, samples):
        if self.broken:
            return False
        self.pending.append(key)
        self.given.append(key)
        self._cfg = getattr(self, "_cfg", {})
        self._cfg[key] = cfg
        return True

    def take(self, timeout=None):
        key = self.pending.pop(0)
        self.timeouts.append(timeout)
        if key in self.stuck:                # never answers: only a timeout gets past it
            assert timeout is not None, "would wait forever"
            self.broken = self.timed_out = True
            return key, False, None
        if self.break_after is not None and self.answers >= self.break_after:
            self.broken = True
            return key, False, None
        self.answers += 1
        if key in self.fail:
            return key, False, None
        return key, True, ("worker", self.fn(self._cfg[key]))

    def close(self):
        pass


def cfg_of(cells, dt):
    return {"domain": {"cells": cells}, "time": {"end": 28800.0, "dt": dt}}


ITEMS = [("t2", cfg_of(40, 900.0), 8), ("t4", cfg_of(40, 1800.0), 8), ("coarse", cfg_of(20, 900.0), 8),
         ("fine", cfg_of(80, 900.0), 8)]


def value(cfg):
    return cfg["domain"]["cells"] * 1000 + cfg["time"]["dt"]


def here(cfg, samples):
    return ("here", value(cfg))


def test_cost_counts_steps_and_cells():
    assert cost(cfg_of(40, 900.0)) == pytest.approx(32 * 1.2)
    assert cost(cfg_of([100, 10], 60.0)) == pytest.approx(480 * 6.0)


def test_without_a_worker_everything_runs_here():
    pool = Pool(None)
    pool.prefetch(ITEMS)
    for key, c, n in ITEMS:
        assert pool.result(key, c, n, here) == ("here", value(c))
    assert pool.from_worker == 0


def test_the_worker_takes_the_last_companions_up_to_half_the_cost():
    w = FakeWorker(value)
    pool = Pool(w)
    pool.prefetch(ITEMS)
    # costs 38.4, 19.2, 35.2, 44.8 (total 137.6): the worker gets fine and coarse (80.0)
    assert w.given == ["fine", "coarse"]
    got = {key: pool.result(key, c, n, here) for key, c, n in ITEMS}
    assert got == {"t2": ("here", 40900.0), "t4": ("here", 41800.0), "coarse": ("worker", 20900.0),
                   "fine": ("worker", 80900.0)}
    assert pool.from_worker == 2
    pool.prefetch(ITEMS[:2])                     # a new estimate's companions: shared out anew
    assert w.given == ["fine", "coarse", "t4"]


def test_a_new_estimate_drops_what_an_earlier_one_queued_and_did_not_ask_for():
    w = FakeWorker(value)
    pool = Pool(w)
    pool.prefetch(ITEMS)                         # this process's share: t2, t4
    assert [k for k, _, _ in pool.queue] == ["t2", "t4"]
    pool.prefetch([("other", cfg_of(16, 900.0), 8)])
    assert [k for k, _, _ in pool.queue] == ["other"]          # t2 and t4 dropped (too cheap to give away)


def test_a_queued_companion_that_fails_while_waiting_fails_when_it_is_asked_for():
    """While this process waits for the worker's companion it runs its own queued ones; one
    of them failing (a StepFailure) is not the waited one's failure: the waited one comes
    back, and the failing one raises when the estimate asks for it."""
    class Failure(Exception):
        pass

    def here_failing_t4(cfg, samples):
        if cfg["time"]["dt"] == 1800.0:
            raise Failure("t4 failed")
        return ("here", value(cfg))
    w = FakeWorker(value)
    pool = Pool(w)
    pool.prefetch(ITEMS)
    assert pool.result("fine", ITEMS[3][1], 8, here_failing_t4) == ("worker", 80900.0)
    assert pool.result("t2", ITEMS[0][1], 8, here_failing_t4) == ("here", 40900.0)
    with pytest.raises(Failure):
        pool.result("t4", ITEMS[1][1], 8, here_failing_t4)
    pool.prefetch(ITEMS)                         # a failed companion is not given to the worker again
    assert w.given.count("t4") == 0


def test_a_companion_the_worker_fails_is_run_here():
    w = FakeWorker(value, fail={"fine"})
    pool = Pool(w)
    pool.prefetch(ITEMS)
    got = {key: pool.result(key, c, n, here) for key, c, n in ITEMS}
    assert got["fine"] == ("here", 80900.0) and got["coarse"] == ("worker", 20900.0)


def test_a_worker_that_dies_costs_time_not_answers():
    w = FakeWorker(value, break_after=0)
    pool = Pool(w)
    pool.prefetch(ITEMS)
    got = {key: pool.result(key, c, n, here) for key, c, n in ITEMS}
    assert all(v == ("here", value(c)) for (key, c, _), v in zip(ITEMS, got.values()))
    pool.prefetch(ITEMS)                         # a broken worker is given nothing more
    assert w.given == ["fine", "coarse"]


def test_a_worker_that_does_not_answer_in_time_is_given_up():
    """A stuck worker costs a bounded wait: this process runs that companion and the worker's
    others itself, with the same answers."""
    w = FakeWorker(value, stuck={"fine"})
    pool = Pool(w)
    pool.prefetch(ITEMS)
    assert w.given == ["fine", "coarse"]
    got = {key: pool.result(key, c, n, here) for key, c, n in ITEMS}
    assert got == {key: ("here", value(c)) for key, c, _ in ITEMS}
    assert w.broken and w.timed_out and pool.from_worker == 0
    # the wait was bounded by this process's own rate (t2 and t4 were run here first, in
    # microseconds): the slack, and not much more
    assert w.timeouts == [pytest.approx(companions.WAIT_SLACK, abs=0.5)]


def test_the_wait_for_the_worker_follows_this_process_s_own_rate():
    pool = Pool(FakeWorker(value))
    pool.prefetch(ITEMS)
    assert pool.wait_limit("fine") is None           # nothing timed here yet: no limit
    pool.here_cost, pool.here_seconds = 100.0, 0.5    # 5 ms per unit of cost
    c = cost(ITEMS[3][1])
    assert pool.wait_limit("fine") == pytest.approx(companions.WAIT_FACTOR * 0.005 * c + companions.WAIT_SLACK)


def test_while_the_worker_runs_this_process_does_its_own_share_first():
    order = []

    def here_logged(cfg, samples):
        order.append(value(cfg))
        return ("here", value(cfg))
    w = FakeWorker(value)
    pool = Pool(w)
    pool.prefetch(ITEMS)
    # asked for the worker's companion first: this process runs its queued ones meanwhile
    assert pool.result("fine", ITEMS[3][1], 8, here_logged) == ("worker", 80900.0)
    assert order == [40900.0, 41800.0]
    assert pool.result("t2", ITEMS[0][1], 8, here_logged) == ("here", 40900.0)
    assert order == [40900.0, 41800.0]


def test_key_names_the_whole_config():
    a, b = cfg_of(40, 900.0), cfg_of(40, 900.0)
    assert companions.key_of(a, 8) == companions.key_of(b, 8)
    b["physics"] = {"xi": 2.0}
    assert companions.key_of(a, 8) != companions.key_of(b, 8)
    assert companions.key_of(a, 8) != companions.key_of(a, 4)


@pytest.mark.parametrize("sets, rechosen", [
    ([], False),                                               # the first candidate is the choice
    (["accuracy.target=1e-2"], False),     # two steps per report interval: the run is the rounds' companion
    (["discretisation.degree=1", "accuracy.target=1e-2"], True),  # three rounds: the run is made again
])
def test_runs_with_and_without_the_worker_are_the_same(tmp_path, sets, rechosen):
    """End to end: `cellmig run` forks the worker, runs the choice's first candidate beside its
    companions and confirms it after (accuracy.Speculation), or makes the chosen run again;
    the history and every number of the estimate are those of the run without the worker
    (bit for bit)."""
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    for k in ("OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_RANK", "PMI_SIZE", "HYDRA_CONTROL_FD"):
        env.pop(k, None)
    out, hist, logs = {}, {}, {}
    for w in ("0", "1"):
        d = tmp_path / f"w{w}"
        args = ["--set", "time.end=2 h", "--set", "output.fields=false", "--set", "output.figures=false"]
        args += [x for kv in sets for x in ("--set", kv)]
        r = subprocess.run([sys.executable, "-m", "cellmig", "run", "-o", str(d), "-q", *args],
                           env=dict(env, CELLMIG_COMPANION_WORKER=w), cwd=ROOT, capture_output=True, text=True,
                           timeout=300)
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
import os, sys, json
from cellmig import cli
from cellmig.app import companions
cli.quick_singleton_mpi()             # as the command does
companions.start_early([])
w = companions._pool["worker"]
assert w is not None, "no worker"

class Comm:
    def Get_size(self):
        return 1

pool = companions.pool(Comm())
mode = sys.argv[1]
items = [("a", {"domain": {"cells": 8}, "time": {"end": 100.0, "dt": 10.0}}, 8),
         ("b", {"domain": {"cells": 8}, "time": {"end": 100.0, "dt": 10.0}, "nonsense": 1}, 8)]
if mode == "killed":
    os.kill(w.pid, 9)
    os.waitpid(w.pid, 0)
    w.pid = os.getpid() + 10 ** 6     # (reaped here: close() must not wait for it again)
if mode == "stuck":
    os.kill(w.pid, 19)                # SIGSTOP: alive, never answering
    pool.here_cost, pool.here_seconds = 1.0, 0.001   # as if this process had timed a companion
import time
t0 = time.monotonic()
pool.prefetch(items, busy=1e9)        # everything to the worker
got = [pool.result(k, c, n, lambda c, n: ("here", c["domain"]["cells"])) for k, c, n in items]
waited = time.monotonic() - t0
pid, broken, answered, timed_out = w.pid, w.broken, pool.from_worker, w.timed_out
companions.stop()
print(json.dumps({"got": got, "pid": pid, "broken": broken, "from_worker": answered, "timed_out": timed_out,
                  "waited": waited}))
"""


@pytest.mark.parametrize("mode", ["failing", "killed", "stuck"])
def test_a_real_worker_that_fails_or_dies_leaves_the_answers_to_this_process(mode):
    """The forked worker: companions it cannot run (a config that is no scene), a worker
    killed before it answers and one stopped (alive, silent) are run here; the command then
    ends with no worker left."""
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", PYTHONPATH=ROOT)
    for k in ("OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_RANK", "PMI_SIZE", "HYDRA_CONTROL_FD", "CELLMIG_COMPANION_WORKER"):
        env.pop(k, None)
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("the worker is used with two usable cores")
    r = subprocess.run([sys.executable, "-c", WORKER_SCRIPT, mode], env=env, cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["got"] == [["here", 8], ["here", 8]]
    assert out["from_worker"] == 0
    # failing: the worker answered (not ok) and is well; killed, stuck: it is known broken
    assert out["broken"] == (mode != "failing")
    assert out["timed_out"] == (mode == "stuck")
    assert "Traceback" not in r.stderr
    if mode == "stuck":          # one bounded wait (the slack), then the rest without waiting
        assert companions.WAIT_SLACK <= out["waited"] < companions.WAIT_SLACK + 3.0
    if mode != "killed":
        assert not os.path.exists(f"/proc/{out['pid']}")          # ended and reaped
