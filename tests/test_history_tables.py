"""history.csv in 2D: the y extent and centroid, and in any dimension the stress and
traction extremes with where they are."""
import csv
import math

import numpy as np
import pytest

from conftest import run_cellmig


def run(tmp_path, *args):
    d = tmp_path / "r"
    r = run_cellmig("run", "-o", d, "-q", "--set", "accuracy.target=null", "--set", "output.fields=false",
                    "--set", "output.figures=false", *args)
    assert r.returncode == 0, r.stderr
    with open(d / "history.csv") as fh:
        return list(csv.DictReader(fh))


def test_a_strip_has_the_traction_peak_at_its_edge_and_no_y(tmp_path):
    rows = run(tmp_path, "--set", "domain.cells=50", "--set", "time.end=10 min")
    r0 = rows[0]
    assert math.isnan(float(r0["y_min"])) and math.isnan(float(r0["y_centroid"]))
    # t = 0: p = ±1 at the edge nodes, 0 inside, so |f p| peaks at the edge cells' outer Gauss
    # point: f_ref * (1/2 + sqrt(3)/6) at x = ±(250 - 10 (1/2 - sqrt(3)/6)) um
    g = 0.5 + math.sqrt(3) / 6
    assert float(r0["propulsive_traction_max"]) == pytest.approx(0.25 * g, rel=1e-10)
    assert abs(float(r0["propulsive_traction_max_x"])) == pytest.approx(250 - 10 * (1 - g), rel=1e-10)
    last = rows[-1]
    assert float(last["sigma_xx_max"]) >= float(last["sigma_xx_min"])
    for k in ("sigma_xx_max_x", "sigma_xx_min_x", "propulsive_traction_max_x"):
        assert float(last["x_min"]) <= float(last[k]) <= float(last["x_max"])


def test_a_rectangle_reports_its_y_extent_and_centroid(tmp_path):
    rows = run(tmp_path, "--set", "domain.type=rectangle", "--set", "domain.length=200 um", "--set", "domain.width=40 um",
               "--set", "domain.cells=[20, 4]", "--set", "time.end=10 min")
    for r in rows:        # symmetry planes top and bottom hold the y extent; the scene is symmetric in y
        assert float(r["y_min"]) == pytest.approx(-20.0, abs=1e-9)
        assert float(r["y_max"]) == pytest.approx(20.0, abs=1e-9)
        assert abs(float(r["y_centroid"])) < 1e-9
        # the current area is the extent times the width (to 0.1 %: the edges stay nearly straight)
        assert float(r["area"]) == pytest.approx((float(r["x_max"]) - float(r["x_min"])) * 40.0, rel=1e-3)
    assert np.isfinite(float(rows[-1]["sigma_xx_max_y"])) and abs(float(rows[-1]["sigma_xx_max_y"])) <= 20.0


def test_a_disc_reports_its_y_extent(tmp_path):
    rows = run(tmp_path, "--set", "domain.type=disc", "--set", "domain.radius=60 um", "--set", "domain.cell_size=15 um",
               "--set", "time.end=20 min", "--set", "time.dt=5 min")
    r0, r1 = rows[0], rows[-1]
    # vertices lie on the circle, 15 um apart: the topmost is within 60 (1 - cos(15/60)) of y = 60
    for v in (float(r0["y_max"]), -float(r0["y_min"])):
        assert 60.0 * math.cos(15.0 / 60.0) <= v <= 60.0 + 1e-9
    assert abs(float(r0["y_centroid"])) < 1.0 and abs(float(r0["x_centroid"])) < 1.0
    assert float(r1["y_max"]) - float(r1["y_min"]) > 120.0          # it spreads in y as well
