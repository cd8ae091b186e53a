"""Bounded inputs: configs that
expand or nest without end, data files that are FIFOs or devices, meshes the machine cannot
hold, fit data at the edge of floating point, units of scale 0, steps below dt_min, a free
parameter without effect, moduli where float64 keeps no digits, a .vti that is not one.

Each test is a reproduction of the adversarial trial's command, and each ends in seconds.
"""
import json
import os

import numpy as np
import pytest

from conftest import PAPER, ROOT, run_cellmig

from cellmig.config import ConfigError, load_config
from cellmig.config.yamlio import YAMLError, load


def _validate(path, *sets, timeout=60):
    args = ["validate", str(path)]
    for s in sets:
        args += ["--set", s]
    return run_cellmig(*args, timeout=timeout)


def _one_line_error(r, *words):
    assert r.returncode == 2, (r.returncode, r.stdout[-2000:], r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


# -- unbounded inputs ------------------------------------------------------------------

def _billion_laughs(levels=10):
    lines = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 10) + "]")
    return "\n".join(lines) + "\n"


def test_billion_laughs_is_refused_at_once(tmp_path):
    """10 levels of ×10 anchors (1e10 values) under unknown keys: refused in about a second,
    naming the file, the line and the bound, before anything is expanded."""
    cfg = tmp_path / "laughs.yaml"
    cfg.write_text("domain: {type: interval, cells: 20}\n" + _billion_laughs())
    r = _validate(cfg, timeout=30)        # expanding 1e10 values would not end: the timeout fails it
    _one_line_error(r, "laughs.yaml:", "the config expands to more than 100000 values (YAML aliases)")
    # the same bound in the loader, without a process
    with pytest.raises(YAMLError, match="expands to more than"):
        load(_billion_laughs(), "x.yaml")
    # aliases within the bound still load
    data, _ = load("base: &b {mu: 2 kPa}\nmodel: {material: *b}\n", "ok.yaml")
    assert data["model"]["material"] == {"mu": "2 kPa"}


@pytest.mark.parametrize("text", [
    "x: " + "[" * 100_000 + "]" * 100_000,                      # 100 000 nested flow lists
    "x: " + "{a: " * 5000 + "1" + "}" * 5000,                    # 5 000 nested flow maps
    "".join("  " * i + f"k{i}:\n" for i in range(5000)) + "  " * 5000 + "v: 1\n",   # block maps
])
def test_deep_nesting_is_a_clean_error(tmp_path, text):
    if len(text) > 1_000_000:       # the block maps are 25 MB: the size bound answers first
        with pytest.raises(YAMLError, match="more than the 1000000"):
            load(text, "deep.yaml")
        text = "".join("  " * i + f"k{i}:\n" for i in range(200)) + "  " * 200 + "v: 1\n"
    with pytest.raises(YAMLError, match="nested more than 64 levels deep"):
        load(text, "deep.yaml")
    cfg = tmp_path / "deep.yaml"
    cfg.write_text(text)
    _one_line_error(_validate(cfg), "deep.yaml:", "nested more than 64 levels deep")


def test_an_alias_inside_its_own_node_is_refused():
    with pytest.raises(YAMLError, match="refers to a node that contains it"):
        load("a: &x [1, *x]\n", "cycle.yaml")


def test_config_file_size_is_bounded(tmp_path):
    cfg = tmp_path / "big.yaml"
    cfg.write_text("domain: {type: interval, cells: 20}\n" + "#" * 1_100_000 + "\n")
    _one_line_error(_validate(cfg), "big.yaml", "larger than the 1 MB")


@pytest.mark.parametrize("kind", ["fifo", "dev_zero", "config_fifo"])
def test_fifo_and_device_data_files_are_refused_at_once(tmp_path, kind):
    """A substrate profile that is a FIFO (no writer: open() would block for ever) or
    /dev/zero (endless): refused before it is opened, within seconds."""
    fifo = tmp_path / "profile.csv"
    os.mkfifo(fifo)
    target = str(fifo) if kind != "dev_zero" else "/dev/zero"
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"domain: {{type: interval, cells: 20}}\nmodel:\n  substrate: {{type: profile, file: {target}}}\n")
    # opening a FIFO nobody writes blocks for ever, /dev/zero never ends: the timeouts fail those
    if kind == "config_fifo":
        r = run_cellmig("validate", str(fifo), timeout=20)
        _one_line_error(r, "is a FIFO")
    else:
        r = _validate(cfg, timeout=20)
        _one_line_error(r, "c.yaml:3: model.substrate.file:", "not a regular file",
                        "a FIFO" if kind == "fifo" else "a device")


def test_data_file_size_is_bounded(tmp_path, monkeypatch):
    from cellmig.config import schema
    monkeypatch.setattr(schema, "DATA_FILE_LIMIT", 100)
    prof = tmp_path / "p.csv"
    prof.write_text("x,E\n" + "".join(f"{i},20\n" for i in range(100)))
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"domain: {{type: interval, cells: 20}}\nmodel:\n  substrate: {{type: profile, file: {prof}}}\n")
    with pytest.raises(ConfigError, match=r"larger than the 0.0001 MB a data file may be"):
        load_config(str(cfg))


@pytest.mark.parametrize("sets, words", [
    (["model.reduction=membrane", "domain={type: rectangle, cells: [100000, 100000]}"], ["domain.cells: about 4e+10 unknowns", "TB"]),
    (["model.reduction=solid", "domain={type: box, cells: 1000}"], ["domain.cells: about 7e+09 unknowns", "TB"]),
    (["model.reduction=membrane", "domain={type: disc, radius: 1 mm, cell_size: 0.02 um}"], ["domain.cell_size: about", "unknowns"]),
])
def test_a_mesh_the_machine_cannot_hold_is_refused_naming_the_estimate(sets, words):
    r = _validate(PAPER, *sets)
    line = _one_line_error(r, *words, "of memory on this host", "this machine has")


RUN_HERE = [
    [],
    ["model.reduction=membrane", "domain={type: rectangle, length: 500 um, width: 20 um, cells: [2500, 100]}"],
    ["model.reduction=solid", "domain={type: box, length: 500 um, width: 10 um, height: 6 um, cells: [160, 8, 8]}"],
    ["model.reduction=membrane", "domain={type: disc, radius: 250 um, cell_size: 1 um}"],
]


def test_memory_estimate_counts_the_unknowns_and_passes_what_runs_here():
    """The estimate counts u and p (and the solid's pressure) on the mesh's nodes; the
    benchmarks' largest sizes (docs/solvers.md: the 1e6-unknown membrane, the 5.3e5-unknown
    slab) and a fine disc pass validate: the estimate is a lower bound."""
    for sets in RUN_HERE:
        r = _validate(PAPER, *sets)
        assert r.returncode == 0, (sets, r.stderr)
    from cellmig.config.resources import estimate
    cfg, _ = load_config(os.path.join(ROOT, "configs", "membrane_strip.yaml"))
    n, nbytes = estimate(cfg, 2)
    nx, ny = cfg["domain"]["cells"]
    assert n == 4 * (nx + 1) * (ny + 1)          # u and p, two components each, P1
    cfg, _ = load_config(os.path.join(ROOT, "configs", "slab_strip.yaml"))
    nx, ny, nz = cfg["domain"]["cells"]
    deg = cfg["discretisation"]["degree"]
    p2 = (deg * nx + 1) * (deg * ny + 1) * (deg * nz + 1)
    p1 = (nx + 1) * (ny + 1) * (nz + 1)
    assert estimate(cfg, 3)[0] == 6 * p2 + (p1 if cfg["model"]["reduction"]["pressure_degree"] == 1 else p2)


# -- fit data at the edge of floating point --------------------------------------------

FIT_SETS = ["domain.cells=10", "time.end=1 h", "time.dt=600 s", "output.fields=false", "output.figures=false"]


@pytest.mark.parametrize("header, row, words", [
    ("t [h],x_max", "0.5,1e308", "column 'x_max': 1e+308 um is beyond what a fit can weigh"),
    ("t [h],x_max [mm]", "0.5,1e306", "column 'x_max': inf um is beyond what a fit can weigh"),
    ("t [h],x_max,x_max_sd", "0.5,300,1e-300", "column x_max_sd: 1e-300 um weighs the residual by 1e+300"),
    ("t [h],x_max [um*0]", "0.5,300", "column 'x_max': unit [um*0]:"),
])
def test_fit_data_that_would_overflow_chi2_is_refused_with_file_and_line(tmp_path, header, row, words):
    d = tmp_path / "d.csv"
    d.write_text(f"{header}\n{row}\n")
    args = ["fit", os.path.join(ROOT, "configs", "gradient_i.yaml"), "--data", str(d), "--free",
            "model.flow_rule.gamma", "-o", str(tmp_path / "fit")]
    for s in FIT_SETS:
        args += ["--set", s]
    r = run_cellmig(*args, timeout=120)
    line = _one_line_error(r, words)
    assert f"{d}:{1 if 'um*0' in header else 2}:" in line, line


def test_the_fitter_ends_a_non_finite_chi2_with_a_message():
    """Observations beyond float64's reach (built without the reader's check): a FitFailure
    naming chi2, never `TypeError: 'NoneType' object is not subscriptable`."""
    from cellmig.fit.data import Observations
    from cellmig.fit.fitting import FitFailure, fit
    from cellmig.fit.parameters import parse_free
    cfg, _ = load_config(os.path.join(ROOT, "configs", "gradient_i.yaml"), FIT_SETS)
    times = np.array([1200.0, 2400.0, 3600.0])
    obs = Observations("d.csv", times, ["x_max"], np.full((3, 1), 1e308), np.full((3, 1), 1e-300),
                       np.array([2, 3, 4]))
    with pytest.raises(FitFailure, match="chi2|not finite|not a number"):
        fit(cfg, [parse_free(cfg, "model.flow_rule.gamma")], obs, max_evaluations=4)


@pytest.mark.parametrize("value", ["2 kPa*0", "2 kPa*1e400", "2 kPa*nan"])
def test_a_unit_of_scale_zero_inf_or_nan_is_refused_in_configs(value):
    r = _validate(PAPER, f"model.material.mu={value}")
    _one_line_error(r, "model.material.mu:", "a unit must be a finite, non-zero multiple of kPa")


# -- no step is accepted below dt_min, on 1 and 2 ranks alike ------------------------

STEEP = ["model.substrate={type: formula, expression: 'where(x > 265, log(270 - x), 20)'}", "model.traction.xi=8 Pa",
         "time.end=2 h", "output.fields=false", "output.figures=false", "accuracy.estimate=false"]


def _run(tmp_path, name, sets, ranks=1):
    args = ["run", PAPER, "-o", str(tmp_path / name)]
    for s in sets:
        args += ["--set", s]
    return run_cellmig(*args, ranks=ranks, timeout=240)


@pytest.mark.parametrize("ranks", [1, 2])
def test_no_step_is_accepted_below_dt_min(tmp_path, ranks):
    """The substrate's log(270 - x) steepens under the edge until Newton fails: the run ends
    with "time step failed ... down to dt_min", status failed, exit 1, on 1 and on 2 ranks (before: a step of
    1.1e-10 s accepted on 1 rank, far below dt_min = 6e-5 s)."""
    import csv
    r = _run(tmp_path, f"r{ranks}", STEEP, ranks)
    assert r.returncode == 1, (r.returncode, r.stdout[-2000:], r.stderr[-3000:])
    assert "cellmig: run failed: time step failed at t = " in r.stderr, r.stderr[-3000:]
    assert "down to dt_min = 6e-05 s converged" in r.stderr, r.stderr[-3000:]
    assert "error on rank" not in r.stderr and "Traceback" not in r.stderr, r.stderr[-3000:]
    info = json.load(open(tmp_path / f"r{ranks}" / "run.json"))
    assert info["status"] == "failed" and info["reason"].startswith("time step failed at t = ") \
        and "down to dt_min = 6e-05 s converged" in info["reason"], info["reason"]
    t = [float(row["t"]) for row in csv.DictReader(open(tmp_path / f"r{ranks}" / "history.csv"))]
    assert len(t) > 5 and min(np.diff(t)) >= 6e-5 * (1 - 1e-9), min(np.diff(t))


@pytest.mark.parametrize("ranks", [1, 2])
def test_a_solver_error_is_a_collective_step_failure(tmp_path, ranks):
    """A PETSc error inside the step's solve (here the user's -ksp_error_if_not_converged on a
    solve that cannot converge): a failed step with its words on every rank, exit 1, not an
    exception on one rank and MPI_Abort."""
    r = _run(tmp_path, f"k{ranks}", ["time.end=1 h", "output.fields=false", "output.figures=false",
                                     "accuracy.estimate=false",
                                     "solver.petsc_options={ksp_error_if_not_converged: true, ksp_type: gmres, "
                                     "pc_type: none, ksp_max_it: 1}"], ranks)
    assert r.returncode == 1, (r.returncode, r.stderr[-3000:])
    assert "run failed: time step failed at t = 0 s" in r.stderr and "did not converge" in r.stderr, r.stderr[-3000:]
    assert "error on rank" not in r.stderr and "MPI_ABORT" not in r.stderr, r.stderr[-3000:]
    assert json.load(open(tmp_path / f"k{ranks}" / "run.json"))["status"] == "failed"


# -- quantities that mean nothing -----------------------------------------------------

def test_a_free_parameter_without_effect_is_warned(tmp_path):
    """E0 of a linear gradient does not enter the model when xi = 0 (only the gradient does):
    fit.json and the terminal say it is not identifiable (before: E0 = 20 +- 6e12 kPa, no word)."""
    d = tmp_path / "d.csv"
    d.write_text("t [h],x_max,x_max_sd\n0.5,252,0.1\n1,254,0.1\n")
    args = ["fit", os.path.join(ROOT, "configs", "gradient_i.yaml"), "--data", str(d), "--free", "model.substrate.E0",
            "-o", str(tmp_path / "fit")]
    for s in FIT_SETS:
        args += ["--set", s]
    r = run_cellmig(*args, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    words = "model.substrate.E0 has no measurable effect on the data: not identifiable; its standard error is meaningless"
    assert f"warning: {words}" in r.stderr, r.stderr[-3000:]
    rec = json.load(open(tmp_path / "fit" / "fit.json"))
    assert any(w.startswith(words) for w in rec["warnings"]), rec["warnings"]


def test_unmeasurable_names_the_parameter_the_data_do_not_see():
    from cellmig.fit.fitting import unmeasurable
    from cellmig.fit.parameters import FreeParameter
    free = [FreeParameter("model.a", None, 1.0, 0.0, 10.0, True, 1.0), FreeParameter("model.b", None, 1.0, 0.0, 10.0, True, 1.0)]
    Jt = np.array([[1.0, 1e-13], [2.0, 0.0]])
    out = unmeasurable(free, np.array([1.0, 1.0]), Jt, np.array([0.1, 1e12]))
    assert len(out) == 1 and out[0].startswith("model.b has no measurable effect"), out
    assert not unmeasurable(free, np.array([1.0, 1.0]), np.array([[1.0, 0.5], [2.0, 0.3]]), np.array([0.1, 0.2]))


@pytest.mark.parametrize("expr, words", [
    ("20 - 0.1*x", "model.substrate.expression: the formula is"),
    ("-5", "model.substrate.expression: the formula is -5 at"),
])
def test_a_formula_stiffness_that_is_not_positive_is_refused(expr, words):
    r = _validate(PAPER, f"model.substrate={{type: formula, expression: '{expr}'}}")
    line = _one_line_error(r, words, "outside its range (> 0")


def test_the_warning_about_e_below_zero_does_not_blame_a_linear_gradient():
    from types import SimpleNamespace
    from cellmig.model.scene_warnings import _why_not_positive
    from cellmig.physics.substrates import Formula, Linear
    assert "linear gradient" in _why_not_positive(Linear())
    msg = _why_not_positive(Formula(expression="20 - x"))
    assert "linear" not in msg and "formula '20 - x'" in msg


@pytest.mark.parametrize("key", ["model.material.mu", "model.substrate.E"])
def test_moduli_beyond_the_plausible_range_are_refused(key):
    """mu = 1e300 kPa: the displacement underflows and the run reports sigma_xx max 0.0; a
    modulus above 1e6 kPa is refused at validate, the bound named."""
    r = _validate(PAPER, f"{key}=1e300 kPa")
    _one_line_error(r, f"{key}: must be <= 1e+06 kPa, got '1e300 kPa'")


# -- a .vti that is not one ------------------------------------------

@pytest.mark.parametrize("content", [b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4, os.urandom(2048)])
def test_a_vti_that_is_not_a_vtk_image_says_so(tmp_path, content):
    f = tmp_path / "stiffness.vti"
    f.write_bytes(content)
    r = _validate(PAPER, f"model.substrate={{type: image, file: {f}}}")
    _one_line_error(r, "model.substrate.file:", "not a readable VTK image file")
