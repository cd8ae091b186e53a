"""How much memory bandwidth a second rank adds on this machine (a STREAM-like `add`).

    python benchmarks/studies/bandwidth.py [--quick] [--out benchmarks/results/bandwidth.json]

A sparse matrix–vector product streams the matrix from memory once per product; where the
matrix does not fit in the caches, its speed is the memory bandwidth the ranks share. This
script measures that bandwidth with one process and with two at once (a = b + c on arrays
far larger than the caches, every repeat started in all processes together, the best of the
repeats in each; `--quick`: smaller arrays and fewer repeats), so that a 2-rank speed-up of a solve can be read against what the memory
allows (docs/solvers.md, "What limits the slab's 2-rank speed-up").
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import sys

import numpy as np

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # benchmarks/ (studies/ is inside it)
sys.path.insert(0, HERE)

from common import timed, write_result  # noqa: E402


def _add_rate(n: int, repeats: int, start, out):
    """The a = b + c rate in GB/s (3 arrays of 8-byte numbers: 2 read, 1 written), the median
    of `repeats` runs (common.TIMING_RULE; one uncounted run first touches the pages)."""
    a, b, c = np.empty(n), np.ones(n), np.ones(n)
    np.add(b, c, out=a)                     # the warm-up: touch the pages first

    def one():
        start.wait()                        # every run with all processes at once
        return np.add(b, c, out=a)

    out.put(24.0 * n / timed(one, repeats)[0] / 1e9)


def measure(processes: int, n: int, repeats: int) -> float:
    """The summed bandwidth of `processes` processes streaming at once, GB/s."""
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    start = ctx.Barrier(processes)
    ps = [ctx.Process(target=_add_rate, args=(n, repeats, start, q)) for _ in range(processes)]
    for p in ps:
        p.start()
    rates = [q.get() for _ in ps]
    for p in ps:
        p.join()
    return float(sum(rates))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    from cpu_lock import held
    n, repeats, rounds = (2_000_000, 5, 2) if a.quick else (20_000_000, 15, 5)
    one, two = [], []
    with held():
        for _ in range(rounds):                 # interleaved: the machine is shared
            one.append(measure(1, n, repeats))
            two.append(measure(2, n, repeats))
    res = {"quick": a.quick, "array_MB": 8 * n / 1e6,
           "one_process_GBs": one, "two_processes_GBs": two,
           "one_median": statistics.median(one), "two_median": statistics.median(two),
           "ratio": statistics.median(two) / statistics.median(one)}
    print(f"memory bandwidth (a = b + c, {res['array_MB']:.0f} MB arrays): 1 process {res['one_median']:.1f} GB/s, "
          f"2 processes {res['two_median']:.1f} GB/s together: {res['ratio']:.2f}x")
    out = a.out or os.path.join(HERE, "results", "bandwidth_quick.json" if a.quick else "bandwidth.json")
    return write_result(out, res)


if __name__ == "__main__":
    main()
