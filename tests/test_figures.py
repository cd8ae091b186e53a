"""Figures a user looks at (σ_max(t), cell-value profiles, no drawn round-off, the 2D map) and
commands that start without PETSc."""
import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import ENV, PAPER, ROOT, run_cellmig

QUIET = ["--set", "output.fields=false", "-q"]


@pytest.fixture(scope="module")
def strip_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("strip") / "r"
    run_cellmig("run", PAPER, "-o", str(d), "--set", "domain.cells=20", "--set", "time.end=20 min", *QUIET, check=True)
    return d


def _rows(p):
    with open(p, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize("args", [["validate", "configs/homogeneous.yaml"], ["schema"], ["plugins"], ["plot", None]])
def test_commands_that_need_no_petsc_start_without_it(args, strip_run):
    args = [str(strip_run) if a is None else a for a in args]
    code = ("import atexit, sys\n"
            "atexit.register(lambda: print('LOADED', 'petsc4py.PETSc' in sys.modules, 'mpi4py.MPI' in sys.modules, "
            "file=sys.stderr))\n"
            "from cellmig.cli import main\nmain(sys.argv[1:])\n")
    r = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "LOADED False False" in r.stderr, r.stderr


def test_round_off_is_not_drawn_as_a_signal():
    from cellmig.post.charts import Panel, nice_ticks
    from cellmig.post.plotting import MIN_SPAN, expansion_panels
    flat = Panel("net migration", "t [h]", "centroid x [μm]", MIN_SPAN["um"])
    flat.line([0, 1, 2], [3e-14, -3e-14, 1e-14])
    lo, hi = flat.ylim()
    assert hi - lo == pytest.approx(1.0) and lo < -3e-14 and hi > 3e-14
    assert nice_ticks(lo, hi) == pytest.approx([-0.4, -0.2, 0.0, 0.2, 0.4], abs=1e-12)
    real = Panel("", "", "", MIN_SPAN["um"])
    real.line([0, 1], [0.0, 50.0])                    # a real signal keeps its own limits (5 % margins)
    assert real.ylim() == pytest.approx((-2.5, 52.5))
    h = {"t": [0.0, 3600.0], "disp_left": [0.0, -2.0], "disp_right": [0.0, 2.0], "x_centroid": [0.0, 1e-14],
         "sigma_xx_max": [0.0, 5e-6]}
    edges, cen, smax = expansion_panels(h)
    assert cen.ylim()[1] - cen.ylim()[0] == pytest.approx(MIN_SPAN["um"])
    assert smax.ylim()[1] - smax.ylim()[0] == pytest.approx(MIN_SPAN["kPa"])
    assert edges.lines[0]["y"] == [0.0, 2.0]          # the left edge drawn as its distance moved


def test_clamp_span_of_the_matplotlib_figures():
    """The comparison and sweep figures (matplotlib) clamp a flat panel the same way."""
    from cellmig.post.plotting import MIN_SPAN, _figure, clamp_span
    fig, ((ax, bx),) = _figure(1, 2)
    ax.plot([0, 1, 2], [3e-14, -3e-14, 1e-14])
    clamp_span(ax, [3e-14, -3e-14, 1e-14], MIN_SPAN["um"])
    lo, hi = ax.get_ylim()
    assert hi - lo == pytest.approx(1.0) and lo < -3e-14 and hi > 3e-14
    bx.plot([0, 1], [0.0, 50.0])
    clamp_span(bx, [0.0, 50.0], MIN_SPAN["um"])
    assert bx.get_ylim()[1] - bx.get_ylim()[0] > 50.0


def test_chart_ticks_and_labels():
    from cellmig.post.charts import nice_ticks, tick_labels
    assert nice_ticks(0.0, 8.0) == [0, 2, 4, 6, 8]
    assert nice_ticks(-0.4, 8.4) == [0, 2, 4, 6, 8]
    assert nice_ticks(-420.0, 420.0) == [-400, -200, 0, 200, 400]
    assert nice_ticks(0.0, 1.0) == pytest.approx([0, 0.2, 0.4, 0.6, 0.8, 1.0])
    assert nice_ticks(405.2, 405.8) == pytest.approx([405.2, 405.4, 405.6, 405.8])
    assert tick_labels(nice_ticks(405.2, 405.8)) == ["405.2", "405.4", "405.6", "405.8"]
    assert tick_labels([0, 2, 4]) == ["0", "2", "4"]
    assert tick_labels([-0.5, 0.0, 0.5]) == ["−0.5", "0.0", "0.5"]
    assert tick_labels([0.25, 0.5, 0.75]) == ["0.25", "0.50", "0.75"]
    assert tick_labels([0.0, 2e5, 4e5]) == ["0e+00", "2e+05", "4e+05"]
    ticks = nice_ticks(0.0, 1.25e5)                                     # each label reads back as its tick
    assert [float(s.replace("−", "-")) for s in tick_labels(ticks)] == pytest.approx(ticks, rel=0, abs=1e-9)
    near = tick_labels(nice_ticks(99990.0, 100010.0))                  # ticks near 1e5 stay apart
    assert len(set(near)) == len(near) == 5
    from cellmig.post.charts import limits
    lo, hi = limits([1e16], 1e-3)                                       # a span the floats can hold
    assert hi > lo


def test_chart_png_is_a_valid_image_of_its_size(tmp_path):
    from PIL import Image

    from cellmig.post.charts import DPI, Panel, png_bytes, render
    p = tmp_path / "raw.png"
    rgb = bytes([255, 0, 0, 0, 255, 0, 0, 0, 255, 10, 20, 30])       # 2 × 2 pixels
    p.write_bytes(png_bytes(rgb, 2, 2))
    with Image.open(p) as im:
        assert im.size == (2, 2) and im.mode == "RGB" and im.tobytes() == rgb
    a, b = Panel("a", "x", "y"), Panel("b", "x", "y")
    a.line([0, 1, float("nan"), 2, 3], [0, 1, 5, 0, 1], label="a line")
    b.line([0, 1], [1, 1])
    out = render([a, b], str(tmp_path / "two.png"), width_in=4.0, height_in=3.0)
    with Image.open(out) as im:
        assert im.size == (2 * 4 * DPI, 3 * DPI)
        px = np.asarray(im)
    assert (px != 255).any(axis=2).mean() > 0.01          # something is drawn ...
    assert (px == 255).all(axis=2).mean() > 0.8           # ... on a white page
    assert not os.path.exists(out + ".tmp.png")


def test_1d_stress_profile_is_the_cells_values(strip_run):
    """final_cells.npz holds every cell's σ; the figure's profile is those values at the
    cells' current centres, and each node of profile.csv carries the mean of its two cells'
    values (the end nodes: their one cell's)."""
    from cellmig.post.plotting import cell_profile
    with np.load(strip_run / "final_cells.npz") as z:
        fs = {k: z[k] for k in z.files}
    assert fs["X"].shape == (20, 2, 1) and fs["sigma"].shape == (20, 3, 3)
    xc, sc = cell_profile(fs)
    prof = _rows(strip_run / "profile.csv")
    xn = np.array([float(r["x"]) for r in prof])
    sn = np.array([float(r["sigma_xx"]) for r in prof])
    assert len(xc) == 20 and np.all((xc > xn[:-1]) & (xc < xn[1:]))      # one value per cell, at its centre
    assert np.all(np.diff(xc) > 0) and sc.max() > 0.1
    left, right = np.r_[sc[0], sc], np.r_[sc, sc[-1]]                     # the cells each node touches
    assert np.allclose(sn, 0.5 * (left + right), rtol=1e-12, atol=0)
    assert not np.allclose(sn[1:-1], sc[:-1], rtol=1e-6, atol=0)          # not one side's values
    info = json.loads((strip_run / "run.json").read_text())
    assert info["figures"] == ["expansion.png", "profile.png"]            # no map for a 1D run
    assert (strip_run / "expansion.png").stat().st_size > 10000


def test_2d_run_has_the_monolayer_map_with_outlines_over_time(tmp_path):
    from cellmig.model.final_cells import OUTLINES
    d = tmp_path / "m"
    nx, ny = 12, 2
    run_cellmig("run", "configs/membrane_strip.yaml", "-o", str(d), "--set", f"domain.cells=[{nx}, {ny}]",
            "--set", "time.end=30 min", *QUIET, check=True)
    info = json.loads((d / "run.json").read_text())
    assert "monolayer.png" in info["figures"] and (d / "monolayer.png").stat().st_size > 10000
    with np.load(d / "final_cells.npz") as z:
        fs = {k: z[k] for k in z.files}
    t, segs = fs["outline_t"], fs["outline_x"]
    assert len(t) == OUTLINES + 1 and t[0] == 0.0 and t[-1] == pytest.approx(1800.0)
    assert segs.shape[1] == 2 * (nx + ny)                                 # the rectangle's boundary edges
    X = fs["X"].reshape(-1, 2)
    lo, hi = X.min(axis=0), X.max(axis=0)
    p0 = segs[0].reshape(-1, 2)                                           # at t = 0: the reference outline
    on_side = np.isclose(p0[:, 0], lo[0]) | np.isclose(p0[:, 0], hi[0]) | np.isclose(p0[:, 1], lo[1]) | \
        np.isclose(p0[:, 1], hi[1])
    assert on_side.all()
    last = segs[-1].reshape(-1, 2)                                        # the final outline: the spread monolayer
    assert last[:, 0].max() > hi[0] + 1.0 and last[:, 0].min() < lo[0] - 1.0
    hist = _rows(d / "history.csv")
    assert last[:, 0].max() == pytest.approx(float(hist[-1]["x_max"]), rel=1e-9)
