"""Restarts continue the uninterrupted run exactly: every time scheme, internal variables.

A run stopped after step K (as by a signal: checkpoint written, integrator state kept) and
continued from its checkpoint in a fresh Simulation must give the uninterrupted run's
history rows and final fields: bit for bit on one rank, to 1e-12 on two (the mesh is
partitioned anew, so sums are taken in another order).
"""
import csv
import os

import numpy as np
import pytest

from cellmig.core.checkpoint import find

from conftest import ROOT, run_cellmig
MAXWELL = os.path.join(ROOT, "plugins", "cellmig-lab", "configs", "maxwell_strip.yaml")

BASE = ["time.end=40 min", "time.dt=60 s", "domain.cells=60", "output.every=7", "output.figures=false",
        "output.checkpoint_every=0"]
SCHEMES = {
    "beuler": (None, []),
    "bdf2": (None, ["time.method=bdf", "time.order=2"]),
    "bdf2_adaptive": (None, ["time.method=bdf", "time.order=2", "time.adaptive=true", "time.atol=1e-5",
                             "time.rtol=1e-5"]),
    "beuler_adaptive": (None, ["time.adaptive=true", "time.atol=1e-4", "time.rtol=1e-4"]),
    "bdf3": (None, ["time.method=bdf", "time.order=3"]),
    "cn": (None, ["time.method=cn"]),
    "maxwell_bdf2": (MAXWELL, ["time.method=bdf", "time.order=2", "model.material.tau=10 min"]),
    "maxwell_beuler": (MAXWELL, ["model.material.tau=10 min"]),
}


def _history(path):
    with open(path) as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array([[float(v) for v in r] for r in rows[1:]])


def _fields(sim):
    """Every field at the owned nodes, keyed by rounded coordinates, gathered (comparable across partitions)."""
    U = sim.local_solution()
    out = {}
    for f in sim.layout.fields:
        xy, v = sim.layout.owned_node_values(f.name, U)
        g = sim.comm.allgather((xy, v))
        xy = np.vstack([a for a, _ in g])
        v = np.vstack([b for _, b in g])
        order = np.lexsort(xy.T[::-1])
        out[f.name] = (xy[order], v[order])
    internal = {}
    a = sim.problem.assembler
    cent = a.Xq.mean(axis=1)
    for k, v in a.internal.items():
        g = sim.comm.allgather((cent, v))
        c = np.vstack([x for x, _ in g])
        vv = np.concatenate([y for _, y in g])
        order = np.lexsort(c.T[::-1])
        internal[k] = vv[order]
    return out, internal


def _run(cfg, outdir, stop_after=None, restart=False):
    from cellmig.model.simulation import Interrupted, Simulation
    sim = Simulation(cfg, outdir)
    if restart:
        sim.restore(find(os.path.join(outdir, "checkpoints")))

    def on_step(s, step, t, dt, its):
        if stop_after is not None and step == stop_after - 1:
            s._stop = True      # as a signal handler does: seen after the next step
    try:
        sim.run(on_step=on_step)
    except Interrupted:
        pass
    sim.checkpoint()
    sim.close()
    res = _fields(sim), sim.step
    sim.destroy()
    return res


def _pair(tmp_path, comm, name, stop_after):
    from cellmig.config import load_config
    path, extra = SCHEMES[name]
    cfg, _ = load_config(path, BASE + extra)
    full = comm.bcast(str(tmp_path / "full"), root=0)
    part = comm.bcast(str(tmp_path / "part"), root=0)
    (fa, ha), na = _run(cfg, full)
    _, nk = _run(cfg, part, stop_after=stop_after)
    assert nk == stop_after
    (fb, hb), nb = _run(cfg, part, restart=True)
    assert na == nb
    return (full, fa, ha), (part, fb, hb)


@pytest.mark.parametrize("name", sorted(SCHEMES))
def test_restart_is_bit_equal_on_one_rank(tmp_path, comm, name):
    (full, fa, ha), (part, fb, hb) = _pair(tmp_path, comm, name, stop_after=13)
    cols_a, rows_a = _history(os.path.join(full, "history.csv"))
    cols_b, rows_b = _history(os.path.join(part, "history.csv"))
    assert cols_a == cols_b
    assert rows_a.shape == rows_b.shape
    assert np.array_equal(rows_a, rows_b, equal_nan=True), np.abs(rows_a - rows_b).max()
    for f in fa:
        assert np.array_equal(fa[f][1], fb[f][1]), f
    assert set(ha) == set(hb)
    for k in ha:
        assert np.array_equal(ha[k], hb[k]), k


@pytest.mark.parametrize("name", ["bdf2_adaptive", "maxwell_bdf2"])
def test_restart_is_bit_equal_from_the_npz_fallback(tmp_path, comm, name, monkeypatch):
    """Where PETSc has no HDF5 the checkpoint is last.npz (gathered on rank 0): exact too."""
    from cellmig.core import checkpoint_h5
    monkeypatch.setattr(checkpoint_h5, "available", lambda: False)
    (full, fa, ha), (part, fb, hb) = _pair(tmp_path, comm, name, stop_after=13)
    assert os.path.exists(os.path.join(part, "checkpoints", "last.npz"))
    _, rows_a = _history(os.path.join(full, "history.csv"))
    _, rows_b = _history(os.path.join(part, "history.csv"))
    assert np.array_equal(rows_a, rows_b, equal_nan=True)
    for f in fa:
        assert np.array_equal(fa[f][1], fb[f][1]), f
    for k in ha:
        assert np.array_equal(ha[k], hb[k]), k


@pytest.mark.mpi
@pytest.mark.parametrize("name", ["bdf2_adaptive", "maxwell_bdf2", "beuler"])
def test_restart_on_two_ranks_to_1e_12(tmp_path_factory, comm, name):
    tmp = tmp_path_factory.mktemp(name) if comm.Get_rank() == 0 else None
    tmp = comm.bcast(str(tmp) if tmp else None, root=0)
    from pathlib import Path
    (full, fa, ha), (part, fb, hb) = _pair(Path(tmp), comm, name, stop_after=13)
    if comm.Get_rank() == 0:
        _, rows_a = _history(os.path.join(full, "history.csv"))
        _, rows_b = _history(os.path.join(part, "history.csv"))
        assert rows_a.shape == rows_b.shape
        assert np.array_equal(np.isnan(rows_a), np.isnan(rows_b))      # y columns are nan in 1D
        ok = ~np.isnan(rows_a)
        scale = np.maximum(np.abs(rows_a), 1.0)
        assert (np.abs(rows_a - rows_b)[ok] / scale[ok]).max() <= 1e-12
    for f in fa:
        a, b = fa[f][1], fb[f][1]
        assert np.abs(a - b).max() <= 1e-12 * max(1.0, np.abs(a).max()), f
    for k in ha:
        assert np.abs(ha[k] - hb[k]).max() <= 1e-12 * max(1.0, np.abs(ha[k]).max()), k


def test_bdf_restart_used_to_restart_the_history(tmp_path, comm):
    """The old behaviour (a new TSBDF after the restart: order 1, half step) differs from the
    uninterrupted run: the checkpoint's integrator state is what makes the difference."""
    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    path, extra = SCHEMES["bdf2_adaptive"]
    cfg, _ = load_config(path, BASE + extra)
    (fa, _), _ = _run(cfg, str(tmp_path / "full"))
    _run(cfg, str(tmp_path / "part"), stop_after=13)
    sim = Simulation(cfg, str(tmp_path / "part"))
    sim.restore(find(str(tmp_path / "part" / "checkpoints")))
    sim.forget_integrator_state()          # forget the previous steps: a fresh start at order 1
    sim.run()
    fb, _ = _fields(sim)
    sim.close()
    sim.destroy()
    assert not np.array_equal(fa["u"][1], fb["u"][1])


@pytest.mark.parametrize("ranks", [(2, 1), (1, 3)], ids=["2to1", "1to3"])
def test_restart_on_another_number_of_ranks(tmp_path, ranks):
    """Checkpoint on n ranks (BDF2: history and internal state), continue on m: the
    uninterrupted run's history and profile to 1e-10."""
    n, m = ranks
    sets = []
    for s in BASE[1:] + ["time.method=bdf", "time.order=2", "model.material.tau=10 min"]:
        sets += ["--set", s]
    full, part = tmp_path / "full", tmp_path / "part"
    run_cellmig("run", MAXWELL, "-o", str(full), "-q", "--set", "time.end=40 min", *sets, ranks=m, check=True)
    run_cellmig("run", MAXWELL, "-o", str(part), "-q", "--set", "time.end=20 min", *sets, ranks=n, check=True)
    assert (part / "checkpoints" / "last.h5").exists()
    run_cellmig("restart", str(part), "--until", "40 min", "-q", ranks=m, check=True)
    _, ha = _history(full / "history.csv")
    _, hb = _history(part / "history.csv")
    assert ha.shape == hb.shape
    assert np.array_equal(np.isnan(ha), np.isnan(hb))          # y columns are nan in 1D
    ok = ~np.isnan(ha)
    assert (np.abs(ha - hb)[ok] / np.maximum(np.abs(ha), 1.0)[ok]).max() <= 1e-10
    _, pa = _history(full / "profile.csv")
    _, pb = _history(part / "profile.csv")
    assert (np.abs(pa - pb) / np.maximum(np.abs(pa).max(axis=0), 1e-30)).max() <= 1e-10
