"""Reliability: bad input ends in clear errors, faults are handled, long runs stay flat,
numbers are reproducible. docs/reliability.md lists each case with its test."""
import json
import os
import signal
import subprocess
import textwrap
import time

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cellmig.config import ConfigError
from cellmig.config.schema import SCHEMA, resolve
from cellmig.config.yamlio import YAMLError, load
from cellmig.core.expr import Expression, UnsafeExpression
from conftest import CELLMIG, ENV, PAPER, ROOT, hang_guard, run_cellmig



# -- fuzzing the config loader ---------------------------------------------------------------

def _keys(schema, prefix=""):
    out = []
    for k, v in schema.items():
        out.append(prefix + k)
        if isinstance(v, dict):
            out += _keys(v, prefix + k + ".")
    return out


KEYS = _keys(SCHEMA) + ["model.material.mu", "model.material.type", "model.substrate.type", "model.substrate.E",
                        "model.traction.xi", "model.flow_rule.gamma", "domain.cells", "nonsense", "model.x.y",
                        "domain.type", "domain.length", "domain.radius", "domain.symmetry", "domain.leading_edges"]
UNITS = ["kPa", "Pa", "um", "mm", "s", "h", "um^2/s", "kPa*s/um", "um/(MPa*s)", "kPa/mm", "furlong", "", "%", "1/0"]
scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-10**30, 10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.builds(lambda x, u: f"{x} {u}", st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                                                   st.integers(-10**400, 10**400), st.sampled_from(["nan", "inf", "-inf", "1e999", "1e-999"])),
              st.sampled_from(UNITS)),
)
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.sampled_from(["type", "mu", "E", "a", "cells"]), inner, max_size=4)),
                      max_leaves=12)


def _nest(pairs):
    data = {}
    for k, v in pairs:
        cur = data
        parts = k.split(".")
        for p in parts[:-1]:
            nxt = cur.get(p)
            if not isinstance(nxt, dict):
                nxt = cur[p] = {}
            cur = nxt
        cur[parts[-1]] = v
    return data


@settings(max_examples=500, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(KEYS), values), max_size=6))
def test_fuzzed_configs_end_in_clear_errors(pairs):
    text = yaml.safe_dump(_nest(pairs))
    try:
        data, lines = load(text, "fuzz.yaml")
        resolve(data, lines, "fuzz.yaml", ROOT)
    except ConfigError as exc:
        assert str(exc).startswith("fuzz.yaml")
    except YAMLError as exc:
        assert str(exc).startswith("fuzz.yaml")


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.text(max_size=60))
def test_fuzzed_yaml_text_ends_in_clear_errors(text):
    try:
        data, lines = load(text, "fuzz.yaml")
        if isinstance(data, dict):
            resolve(data, lines, "fuzz.yaml", ROOT)
    except (ConfigError, YAMLError) as exc:
        assert "fuzz.yaml" in str(exc)


@pytest.mark.parametrize("text", [
    "__import__('os').system('ls')", "x.__class__", "(lambda: 1)()", "[x for x in y]", "open('f')", "x[0]",
    "globals()", "sin.__name__", "eval('1')", "1 if True else 2 + x.y",
])
def test_unsafe_formulas_are_rejected(text):
    with pytest.raises(UnsafeExpression):
        Expression(text)


def test_safe_formulas_evaluate():
    e = Expression("clip(20 + 0.0575*x, 2, 50) + 0*y")
    x = np.array([-1000.0, 0.0, 1000.0])
    assert np.allclose(e(x=x, y=x, z=x), [2.0, 20.0, 50.0])


# A corpus of hostile formulas: each must end with a clear error, both through Expression and
# through `cellmig validate`. A Python big integer such as 9**9**9 computes for hours inside C,
# where no signal reaches it: the run of the power tower below is a process with a timeout.
HOSTILE = {
    "power tower": "9**9**9 + x", "power tower alone": "9**9**9", "towers": "(9**9)**(9**9)",
    "huge exponent": "x**(10**6)", "huge float power": "10.0**400 * x", "integer literal beyond float": "1" + "0" * 400 + "*x",
    "inf literal": "1e999 + x", "exp overflow": "exp(1e6) + x", "division by zero": "1/0 + x",
    "NaN constant": "(-8)**(1/3) + x", "modulo zero": "20 + x % 0", "overflow on the domain": "exp(x*1e3)",
    "log of negative positions": "20 + log(x)", "sqrt of negative positions": "sqrt(-1 - x*x)",
    "deep unary minus": "-" * 1900 + "x", "unary minus beyond the parser": "-" * 100000 + "x",
    "deep parentheses": "(" * 999 + "x" + ")" * 999, "parentheses beyond the parser": "(" * 5000 + "x" + ")" * 5000,
    "long sum": "+".join(["x"] * 999), "long product": "*".join(["x"] * 600),
    "sum beyond the parser": "+".join(["x"] * 100000), "nested calls": "sin(" * 100 + "x" + ")" * 100,
    "wide balanced tree": "+".join(f"(x*{k}+1)" for k in range(200)), "wrong arity": "where(x)",
    "NUL byte": "x\x00", "huge repeated multiplication": "*".join(["1e300"] * 300),
}
HOSTILE_POINTS = np.array([[-250.0, 0.0, 0.0], [0.0, 0.0, 0.0], [250.0, 0.0, 0.0]])


@pytest.mark.parametrize("text", HOSTILE.values(), ids=HOSTILE.keys())
def test_hostile_formulas_end_with_a_clear_error(text):
    with hang_guard(20), pytest.raises(UnsafeExpression, match="formula"):
        Expression(text).require_finite(HOSTILE_POINTS)


@pytest.mark.parametrize("text", HOSTILE.values(), ids=HOSTILE.keys())
def test_hostile_formulas_are_config_errors_in_validate(text, tmp_path, capsys):
    from cellmig.cli import main
    cfg = tmp_path / "f.yaml"
    cfg.write_text("name: hostile\nmodel:\n  substrate:\n    type: formula\n    expression: " + json.dumps(text) + "\n")
    with hang_guard(20), pytest.raises(SystemExit) as exc:
        main(["validate", str(cfg)])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and f"f.yaml:5: model.substrate.expression: " in err and "Traceback" not in err, err


def test_a_power_tower_formula_ends_run_at_once(tmp_path):
    """The reported case through the real command: `cellmig run` ends at once (exit 2)."""
    cfg = tmp_path / "tower.yaml"
    cfg.write_text('model:\n  substrate: {type: formula, expression: "9**9**9 + x"}\n')
    r = run_cellmig("run", str(cfg), "-o", str(tmp_path / "r"), "-q", timeout=60)
    assert r.returncode == 2 and "exponent 3.8742e+08 is too large" in r.stderr, r.stderr
    assert not (tmp_path / "r").exists()


def test_formulas_are_floats_and_stay_usable():
    # integer arithmetic is float arithmetic (no big integers), comparisons are numbers
    e = Expression("2**10 + 7 % 3 + (x > 0) - (x < 0) * 1")
    assert np.allclose(e(x=np.array([-1.0, 1.0])), [1024.0 + 1.0 - 1.0, 1024.0 + 1.0 + 1.0])
    assert Expression("+".join(["x"] * 50))(x=np.array([2.0])) == 100.0          # long but fine
    assert np.allclose(Expression("(" * 150 + "x" + ")" * 150)(x=np.array([3.0])), 3.0)
    # the whole domain is sampled, its sides included: a formula undefined at one corner is caught
    with pytest.raises(UnsafeExpression, match="not finite on the domain: nan at x = 250, y = 25"):
        from cellmig.config.schema import domain_sample_points
        pts = domain_sample_points({"type": "rectangle", "length": 500.0, "width": 50.0})
        Expression("20 + sqrt(274.9 - x - y)").require_finite(pts)


def test_a_formula_not_finite_on_a_gmsh_mesh_stops_before_the_first_step(tmp_path):
    # a mesh file's extent is known only once meshed: checked on its vertices at the start
    cfg = _msh_config(tmp_path, GOOD_MSH, 'model: {reduction: {type: membrane}, '
                                          'substrate: {type: formula, expression: "20 + log(90 - x)"}}\n')
    r = run_cellmig("run", str(cfg), "-o", str(tmp_path / "r"), "-q", "--set", "domain.leading_edges=[edge]")
    assert r.returncode == 1 and "model.substrate: E_s is not finite on the mesh: nan at (100, 0) um" in r.stderr
    assert "Traceback" not in r.stderr


# -- bad meshes ----------------------------------------------------------------------------------

def _msh_config(tmp_path, mesh_text, extra=""):
    (tmp_path / "m.msh").write_text(mesh_text)
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"domain: {{type: gmsh, file: m.msh, dim: 2}}\n{extra}time: {{end: 10 min}}\n")
    return cfg


GOOD_MSH = """$MeshFormat
2.2 0 8
$EndMeshFormat
$PhysicalNames
2
1 1 "edge"
2 2 "cells"
$EndPhysicalNames
$Nodes
4
1 0 0 0
2 100 0 0
3 100 100 0
4 0 100 0
$EndNodes
$Elements
6
1 1 2 1 1 1 2
2 1 2 1 1 2 3
3 1 2 1 1 3 4
4 1 2 1 1 4 1
5 2 2 2 1 1 2 3
6 2 2 2 1 1 3 4
$EndElements
"""


def test_mesh_file_errors(tmp_path):
    cfg = _msh_config(tmp_path, GOOD_MSH, "model: {reduction: {type: membrane}}\n")
    r = run_cellmig("run", str(cfg), "-o", str(tmp_path / "ok"), "-q", "--set", "domain.leading_edges=[edge]")
    assert r.returncode == 0, r.stderr
    # truncated
    cfg = _msh_config(tmp_path, GOOD_MSH[: len(GOOD_MSH) // 2], "model: {reduction: {type: membrane}}\n")
    r = run_cellmig("run", str(cfg), "-o", str(tmp_path / "t"), "-q", "--set", "domain.leading_edges=[edge]")
    assert r.returncode != 0 and "Traceback" not in r.stderr and "m.msh" in r.stderr
    # unsupported cell type: quadrilaterals
    quads = GOOD_MSH.replace("6\n1 1 2 1 1 1 2", "5\n1 1 2 1 1 1 2").replace(
        "5 2 2 2 1 1 2 3\n6 2 2 2 1 1 3 4\n", "5 3 2 2 1 1 2 3 4\n")
    cfg = _msh_config(tmp_path, quads, "model: {reduction: {type: membrane}}\n")
    r = run_cellmig("run", str(cfg), "-o", str(tmp_path / "q"), "-q", "--set", "domain.leading_edges=[edge]")
    assert r.returncode != 0 and "unsupported cell type" in r.stderr
    # zero-volume element
    flat = GOOD_MSH.replace("4\n1 0 0 0", "5\n1 0 0 0").replace("4 0 100 0\n", "4 0 100 0\n5 50 50 0\n").replace(
        "6\n1 1 2 1 1 1 2", "7\n1 1 2 1 1 1 2").replace("6 2 2 2 1 1 3 4\n", "6 2 2 2 1 1 3 4\n7 2 2 2 1 1 5 3\n")
    cfg = _msh_config(tmp_path, flat, "model: {reduction: {type: membrane}}\n")
    r = run_cellmig("run", str(cfg), "-o", str(tmp_path / "z"), "-q", "--set", "domain.leading_edges=[edge]")
    assert r.returncode != 0 and "zero volume" in r.stderr
    # a boundary name the mesh lacks
    cfg = _msh_config(tmp_path, GOOD_MSH, "model: {reduction: {type: membrane}}\n")
    r = run_cellmig("run", str(cfg), "-o", str(tmp_path / "n"), "-q", "--set", "domain.leading_edges=[front]")
    assert r.returncode != 0 and "no boundary region 'front'" in r.stderr and "edge" in r.stderr


def test_inverted_elements_in_a_mesh_are_reoriented(tmp_path):
    inv = GOOD_MSH.replace("5 2 2 2 1 1 2 3", "5 2 2 2 1 1 3 2")      # clockwise triangle
    cfg = _msh_config(tmp_path, inv, "model: {reduction: {type: membrane}}\n")
    r = run_cellmig("run", str(cfg), "-o", str(tmp_path / "i"), "-q", "--set", "domain.leading_edges=[edge]")
    assert r.returncode == 0, r.stderr


def test_builtin_shape_with_a_wrong_region_is_a_config_error(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("domain: {type: rectangle, length: 100 um, width: 20 um, cells: [10, 2], symmetry: [botom, top]}\n")
    r = run_cellmig("validate", str(cfg))
    assert r.returncode == 2 and "c.yaml:1: domain.symmetry.0: a rectangle has no boundary region 'botom'" in r.stderr
    assert "did you mean 'bottom'?" in r.stderr


# -- faults during a run ---------------------------------------------------------------------------

def test_inverted_element_in_a_newton_iterate_cuts_the_step():
    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    cfg, _ = load_config(os.path.join(ROOT, "configs", "gradient_ii.yaml"),
                         ["model.material.mu=0.05 kPa", "time.dt=8 h", "solver.line_search=basic", "time.dt_min=1 s",
                          "solver.snes_max_it=50", "output.fields=false"])
    sim = Simulation(cfg, None)
    a = sim.problem.assembler
    hits = {"domain": 0}
    orig = sim.problem.assemble_residual

    def counting(t, X, Xd, F):
        orig(t, X, Xd, F)
        if np.isnan(F.getArray()).any():
            hits["domain"] += 1
    sim.problem.assemble_residual = counting
    info = sim.run()
    assert info["rejected"] > 0 and hits["domain"] > 0         # NaN residuals met, steps cut
    s = a.state(sim.t, sim.local_solution(), None)
    assert (1 + s.grads["u"][..., 0, 0] > 0).all()              # and the result is not inside out


def test_nan_in_the_model_stops_the_run_as_failed(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(textwrap.dedent("""\
        model:
          traction: {type: linear_stiffness, xi: 8 Pa}
          substrate: {type: formula, expression: "sqrt(280 - x)"}
        time: {end: 8 h, dt: 10 min}
        """))
    r = run_cellmig("run", str(cfg), "-o", str(tmp_path / "r"), "-q")
    assert r.returncode == 1
    info = json.loads((tmp_path / "r" / "run.json").read_text())
    assert info["status"] == "failed" and "time step failed at t =" in info["reason"]
    assert len((tmp_path / "r" / "history.csv").read_text().splitlines()) > 2     # what was done is kept
    assert (tmp_path / "r" / "fields.pvd").exists()


def test_unwritable_output_is_reported_before_the_run(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    r = run_cellmig("run", PAPER, "-o", str(blocker / "run"), "-q")
    assert r.returncode == 1 and "cannot write to the run folder" in r.stderr and "Traceback" not in r.stderr


def test_sigint_checkpoints_and_marks_interrupted(tmp_path):
    d = tmp_path / "run"
    p = subprocess.Popen(CELLMIG + ["run", PAPER, "-o", str(d), "-q", "--set", "time.end=500 h"], cwd=ROOT, env=ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline and not ((d / "history.csv").exists()
                                          and len((d / "history.csv").read_text().splitlines()) > 20):
        time.sleep(0.2)
    p.send_signal(signal.SIGINT)
    p.communicate(timeout=60)
    assert p.returncode == 128 + signal.SIGINT
    info = json.loads((d / "run.json").read_text())
    assert info["status"] == "interrupted" and "SIGINT" in info["reason"]
    assert (d / "checkpoints" / "last.h5").exists()


def test_a_second_signal_ends_a_run_inside_a_long_step(tmp_path):
    """The first SIGTERM stops the run after the current step (checkpoint, status); a second
    one ends it at once, even inside a step that takes long."""
    (tmp_path / "slow_substrate.py").write_text(textwrap.dedent("""
        import time
        from cellmig.physics.substrates import Uniform
        from cellmig.registries import SUBSTRATES

        @SUBSTRATES.register("slow", source="slow_substrate")
        class Slow(Uniform):
            # a substrate that takes 0.5 s per evaluation (a stand-in for a long step)
            def value(self, x):
                time.sleep(0.5)
                return super().value(x)
        """))
    cfg = tmp_path / "c.yaml"
    cfg.write_text("plugins: [slow_substrate]\nmodel:\n  substrate: {type: slow}\ntime: {end: 8 h}\n")
    env = dict(ENV, PYTHONPATH=str(tmp_path) + os.pathsep + ROOT)
    d = tmp_path / "r"
    p = subprocess.Popen(CELLMIG + ["run", str(cfg), "-o", str(d), "-q", "--allow-plugin", "slow_substrate"], cwd=ROOT, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    while time.time() < deadline and not (d / "history.csv").exists():
        time.sleep(0.1)
    time.sleep(1.0)                       # inside the first step (several evaluations of 0.5 s)
    p.send_signal(signal.SIGTERM)
    time.sleep(0.2)
    p.send_signal(signal.SIGTERM)
    p.communicate(timeout=60)
    assert p.returncode == -signal.SIGTERM, p.returncode      # killed by the signal, not a clean stop


def test_an_exception_on_one_rank_stops_both(tmp_path):
    mod = tmp_path / "rank_bomb.py"
    mod.write_text(textwrap.dedent("""
        from mpi4py import MPI
        from cellmig.core.registry import Param
        from cellmig.physics.substrates import Uniform
        from cellmig.registries import SUBSTRATES

        @SUBSTRATES.register("rank_bomb", source="rank_bomb")
        class Bomb(Uniform):
            '''raises on rank 1 after a while'''
            calls = 0
            def value(self, x):
                Bomb.calls += 1
                if MPI.COMM_WORLD.rank == 1 and Bomb.calls > 40:
                    raise RuntimeError("bomb on rank 1")
                return super().value(x)
        """))
    cfg = tmp_path / "c.yaml"
    cfg.write_text("plugins: [rank_bomb]\nmodel:\n  traction: {type: linear_stiffness, xi: 8 Pa}\n"
                   "  substrate: {type: rank_bomb, E: 20 kPa}\ntime: {end: 8 h}\n")
    env = dict(ENV, PYTHONPATH=str(tmp_path))
    # the other rank left waiting in a collective would hang: the timeout fails the test then
    r = run_cellmig("run", str(cfg), "-o", str(tmp_path / "r"), "-q", "--allow-plugin", "rank_bomb", ranks=2, env=env,
                    timeout=60)
    assert r.returncode != 0 and "bomb on rank 1" in r.stderr


# -- long runs and reproducibility -------------------------------------------------------------------

def _rss_mb():
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


@pytest.mark.slow
def test_ten_thousand_steps_with_flat_memory(tmp_path):
    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    # a coarse strip: every step runs the same code as a fine one (callbacks, recorder,
    # checkpoints) at a fraction of the assembly cost
    cfg, _ = load_config(None, ["domain.cells=20", "time.dt=10 s", "time.end=100000 s", "output.every=1000",
                                "output.checkpoint_every=2500", "accuracy.estimate=false"])
    sim = Simulation(cfg, str(tmp_path))
    samples = {}

    def on_step(s, step, t, dt, its):
        if step in (1000, 10000) or step % 2000 == 0:
            samples[step] = _rss_mb()
    info = sim.run(on_step=on_step)
    sim.close()
    assert info["steps"] == 10000
    # 5 MB over 9 000 steps: a leak of 0.6 kB a step fails (the bound was 10 MB over 18 000)
    assert samples[10000] - samples[1000] < 5.0, samples                # MB
    assert len(os.listdir(tmp_path / "fields")) == 11                    # bounded output
    assert len((tmp_path / "history.csv").read_text().splitlines()) == 10002


def test_bitwise_reproducible_on_one_rank():
    from cellmig.config import load_config
    from cellmig.model.simulation import Simulation
    out = []
    for _ in range(2):
        cfg, _ = load_config(os.path.join(ROOT, "configs", "gradient_ii_gamma.yaml"), ["time.end=2 h", "output.fields=false"])
        sim = Simulation(cfg, None)
        sim.run()
        out.append(sim.local_solution().copy())
    assert np.array_equal(out[0], out[1])


def test_one_and_two_ranks_agree_on_the_strip(tmp_path):
    for ranks in (1, 2):
        r = run_cellmig("run", os.path.join(ROOT, "configs", "gradient_ii_gamma.yaml"), "-o", str(tmp_path / f"r{ranks}"),
                    "-q", "--set", "time.end=2 h", ranks=ranks)
        assert r.returncode == 0, r.stderr
    a = np.loadtxt(tmp_path / "r1" / "profile.csv", delimiter=",", skiprows=1)
    b = np.loadtxt(tmp_path / "r2" / "profile.csv", delimiter=",", skiprows=1)
    assert a.shape == b.shape
    cont = [0, 1, 3, 4]     # x, X, p_x, u_x: continuous fields (σ_xx of P1 jumps at nodes: which cell
    assert np.abs(a[:, cont] - b[:, cont]).max() <= 1e-8 * np.abs(a[:, cont]).max()   # a rank reads it from differs)
    sa = json.loads((tmp_path / "r1" / "run.json").read_text())["summary"]
    sb = json.loads((tmp_path / "r2" / "run.json").read_text())["summary"]
    for k in ("x_min", "x_max", "x_centroid", "sigma_xx_max"):
        assert abs(sa[k] - sb[k]) <= 1e-8 * max(abs(sa[k]), 1.0), k


def test_full_disk_stops_cleanly_with_data_intact(tmp_path):
    mnt = tmp_path / "small"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=300k", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    try:
        r = run_cellmig("run", PAPER, "-o", str(mnt / "run"), "-q", "--set", "output.every=1")
        assert r.returncode == 1 and "No space left on device" in r.stderr and "Traceback" not in r.stderr
        import xml.etree.ElementTree as ET
        from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader
        files = [e.get("file") for e in ET.parse(mnt / "run" / "fields.pvd").getroot().iter("DataSet")]
        assert len(files) > 5
        rd = vtkXMLUnstructuredGridReader()
        rd.SetFileName(str(mnt / "run" / files[-1]))
        rd.Update()
        assert rd.GetOutput().GetNumberOfPoints() == 251
        assert not [f for f in os.listdir(mnt / "run") if f.endswith(".tmp")]
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)
