"""Small things that were wrong (issue: one rank's trouble is every rank's, item 7)."""
import json

import pytest

from cellmig.config import ConfigError, load_config

from conftest import PAPER, run_cellmig


def test_run_json_mpi_string_is_the_library_version_without_nul(tmp_path):
    from mpi4py import MPI
    r = run_cellmig("run", PAPER, "-o", tmp_path / "r", "-q", "--set", "time.end=10 min", "--set", "output.figures=false",
                    timeout=120)
    assert r.returncode == 0, r.stderr
    info = json.loads((tmp_path / "r" / "run.json").read_text())
    assert "\x00" not in info["mpi"]
    assert info["mpi"] == MPI.Get_library_version().replace("\x00", "").strip()
    assert info["mpi_standard"] == "{}.{}".format(*MPI.Get_version())


def _box(tmp_path, dom_h=None, model_h=None):
    dom = "domain: {type: box, length: 100 um, width: 10 um, cells: [4, 1, 1]"
    dom += f", height: {dom_h}}}\n" if dom_h else "}\n"
    text = dom + "model:\n  reduction: {type: solid}\n" + (f"  height: {model_h}\n" if model_h else "")
    p = tmp_path / "box.yaml"
    p.write_text(text + "time: {end: 1 h, dt: 10 min}\n")
    return str(p)


def test_box_height_and_model_height_have_one_source(tmp_path):
    cfg, _ = load_config(_box(tmp_path, dom_h="4 um"), [])
    assert cfg["model"]["height"] == 4.0 and cfg["domain"]["height"] == 4.0
    cfg, _ = load_config(_box(tmp_path, model_h="5 um"), [])
    assert cfg["model"]["height"] == 5.0 and cfg["domain"]["height"] == 5.0
    cfg, _ = load_config(_box(tmp_path, dom_h="6 um", model_h="6 um"), [])
    assert cfg["model"]["height"] == 6.0
    with pytest.raises(ConfigError) as exc:
        load_config(_box(tmp_path, dom_h="4 um", model_h="6 um"), [])
    msg = str(exc.value)
    assert "box.yaml:" in msg and "model.height" in msg and "differs from domain.height (4 um)" in msg
