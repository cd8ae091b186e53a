"""Domains are registered types: the built-in shapes declare what the schema and the scene
builder need, and a third-party shape (plugins/cellmig-shapes: a wound, two sheets either side
of a gap) installs from its folder, is listed, validated and run like a built-in one. A box's
height has one source; a gmsh .geo file gives its named regions and its area."""
import ast
import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from mpi4py import MPI

from cellmig.config import load_config
from cellmig.config.schema import ConfigError
from cellmig.core import gmsh_io
from cellmig.core.fields import DirichletBC, Field, FieldLayout
from cellmig.core.problem import Problem
from cellmig.config import load_builtins
from cellmig.registries import DOMAINS
from conftest import ENV, ROOT, run_cellmig

SHAPES = os.path.join(ROOT, "plugins", "cellmig-shapes")
BUILTIN = ("interval", "rectangle", "box", "disc", "rounded_rectangle", "gmsh")


@pytest.fixture(scope="module")
def shapes_env(tmp_path_factory):
    """cellmig-shapes installed from its folder into a target of its own (the shared venv untouched)."""
    import shutil
    target = tmp_path_factory.mktemp("site")
    # built from a copy of the folder: pip's build products (build/, *.egg-info) stay out of the checkout
    src = tmp_path_factory.mktemp("src") / "cellmig-shapes"
    shutil.copytree(SHAPES, src, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--target", str(target), str(src)], check=True, capture_output=True)
    path = os.pathsep.join(p for p in (ROOT, str(target), os.environ.get("PYTHONPATH")) if p)
    return dict(ENV, PYTHONPATH=path)


def test_builtin_shapes_declare_what_the_schema_needs():
    load_builtins()
    assert set(BUILTIN) <= set(DOMAINS.names())
    rect = DOMAINS.get("rectangle")
    assert rect.dim == 2 and rect.regions == ("left", "right", "bottom", "top")
    assert rect.leading_edges == ("left", "right") and rect.symmetry == ("bottom", "top")
    assert rect.sides["top"] == (1, 1.0) and DOMAINS.get("box").sides["bottom"] == (2, -1.0)
    assert {p.name: p.unit for p in DOMAINS.get("disc").params} == {"radius": "um", "cell_size": "um"}
    assert DOMAINS.get("gmsh").dim is None and DOMAINS.get("gmsh").regions is None


def test_a_shapes_regions_and_parameters_are_checked_from_its_declaration(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("domain: {type: disc, radius: 100 um, symmetry: [edge]}\n")
    with pytest.raises(ConfigError, match=r"domain.symmetry.0: symmetry planes must be straight sides \(a disc's: none\)"):
        load_config(str(cfg), [])
    cfg.write_text("domain: {type: disc, radius: 100 um, width: 5 um}\n")
    with pytest.raises(ConfigError, match=r"domain.width: unknown key"):
        load_config(str(cfg), [])
    cfg.write_text("domain: {type: box, cells: [10, 2]}\n")
    with pytest.raises(ConfigError, match="expected 3 numbers of cells for a box, got 2"):
        load_config(str(cfg), [])
    c, _ = load_config(None, ["domain.type=rectangle", "domain.cells=8"])
    assert c["domain"]["cells"] == [8, 8] and "radius" not in c["domain"]


def _names_from_cellmig(tree):
    """Names a module binds to cellmig objects (its imports from cellmig)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "cellmig":
            out |= {a.asname or a.name for a in node.names}
        elif isinstance(node, ast.Import):
            out |= {(a.asname or a.name).split(".")[0] for a in node.names if a.name.split(".")[0] == "cellmig"}
    return out


def _python_files(top):
    """Every .py file under ROOT/top."""
    for dirpath, _, files in os.walk(os.path.join(ROOT, top)):
        for f in files:
            if f.endswith(".py"):
                yield os.path.join(dirpath, f)


def test_plugins_use_no_private_cellmig_name():
    bad = []
    for path in _python_files("plugins"):
        tree = ast.parse(open(path).read())
        mine = _names_from_cellmig(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "cellmig":
                parts = node.module.split(".") + [a.name for a in node.names]
                bad += [f"{path}:{node.lineno} {p}" for p in parts if p.startswith("_")]
            elif isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
                root = node.value
                while isinstance(root, ast.Attribute):
                    root = root.value
                if isinstance(root, ast.Name) and root.id in mine:
                    bad.append(f"{path}:{node.lineno} {root.id}...{node.attr}")
    assert not bad, bad


def test_no_module_reads_another_objects_private_attributes():
    """Modules talk through public names (the recorder, checkpoints and diagnostics through
    Problem/Assembler methods): `x._name` only on self or cls (and the standard library's
    documented `os._exit`, not an object's attribute)."""
    stdlib = {("os", "_exit")}
    bad = []
    for path in _python_files("cellmig"):
        for n in ast.walk(ast.parse(open(path).read())):
            if (isinstance(n, ast.Attribute) and n.attr.startswith("_") and not n.attr.startswith("__")
                    and not (isinstance(n.value, ast.Name) and n.value.id in ("self", "cls"))
                    and not (isinstance(n.value, ast.Name) and (n.value.id, n.attr) in stdlib)):
                bad.append(f"{os.path.relpath(path, ROOT)}:{n.lineno} {ast.unparse(n)}")
    assert not bad, bad


def _entry_point_names():
    import tomllib
    out = set()
    for d in os.listdir(os.path.join(ROOT, "plugins")):
        p = os.path.join(ROOT, "plugins", d, "pyproject.toml")
        if os.path.exists(p):
            for group in tomllib.load(open(p, "rb")).get("project", {}).get("entry-points", {}).values():
                out |= set(group)
    return out


def test_no_branch_on_a_shape_name_and_no_plugin_type_name_outside_its_module():
    """No `dom["type"] == "box"`, `in ("interval", ...)` or {"disc": ...} outside cellmig/domains,
    and no plugin's type name anywhere in cellmig."""
    plugin_names = _entry_point_names()
    assert "wound" in plugin_names and "maxwell_neo_hookean" in plugin_names
    bad = []
    for path in _python_files("cellmig"):
        inside_domains = os.path.join("cellmig", "domains") in path
        for node in ast.walk(ast.parse(open(path).read())):
            if isinstance(node, ast.Constant) and node.value in plugin_names:
                bad.append(f"{path}:{node.lineno} plugin type {node.value!r}")
            if inside_domains:
                continue
            consts = []
            if isinstance(node, ast.Compare):
                for c in node.comparators:
                    consts += [c] if isinstance(c, ast.Constant) else list(getattr(c, "elts", []))
            elif isinstance(node, ast.Dict):
                consts += [k for k in node.keys if isinstance(k, ast.Constant)]
            bad += [f"{path}:{node.lineno} shape {c.value!r}" for c in consts
                    if isinstance(c, ast.Constant) and c.value in BUILTIN]
    assert not bad, bad


def test_an_uninstalled_plugin_type_is_named_by_the_plugins_own_metadata(tmp_path):
    """cellmig names no plugin type: the package comes from the pyproject.toml of a plugin
    source (plugins/ of the checkout, or CELLMIG_PLUGIN_PATH) that declares the entry point."""
    src = tmp_path / "sources" / "ridge-shapes"
    src.mkdir(parents=True)
    (src / "pyproject.toml").write_text('[project]\nname = "ridge-shapes"\n'
                                        '[project.entry-points."cellmig.domains"]\nridge = "ridge:Ridge"\n')
    cfg = tmp_path / "c.yaml"
    cfg.write_text("domain: {type: ridge}\n")
    r = run_cellmig("validate", str(cfg), env=dict(ENV, CELLMIG_PLUGIN_PATH=str(tmp_path / "sources")))
    assert r.returncode == 2
    assert (f"c.yaml:1: domain.type: domain type 'ridge' is provided by the package ridge-shapes "
            f"(pip install {src}), which is not installed") in r.stderr, r.stderr
    cfg.write_text("domain: {type: ridge}\nmodel: {material: {type: no_such_law}}\n")
    r = run_cellmig("validate", str(cfg), env=ENV)          # without the source: an unknown type, no package named
    assert "unknown domain type 'ridge'" in r.stderr and "provided by" not in r.stderr, r.stderr


STRIP = """name: strip
domain: {type: interval, length: 300 um, cells: 300}
model: {substrate: {type: uniform, E: 20 kPa}}
time: {end: 1 h, dt: 60 s}
output: {fields: false, figures: false}
"""
WOUND = """name: wound, every edge leading
domain: {type: wound, length: 800 um, gap: 200 um, width: 20 um, cell_size: 10 um, leading_edges: [wound, outer]}
model: {reduction: {type: membrane}, substrate: {type: uniform, E: 20 kPa}}
time: {end: 1 h, dt: 60 s}
output: {fields: false, figures: false}
"""


def _last(folder):
    with open(os.path.join(folder, "history.csv")) as fh:
        return {k: float(v) for k, v in list(csv.DictReader(fh))[-1].items()}


def test_the_wound_plugin_installs_is_listed_validated_and_runs_as_two_strips(shapes_env, tmp_path):
    r = run_cellmig("plugins", "--json", env=shapes_env)
    assert r.returncode == 0, r.stderr
    wound = next(d for d in json.loads(r.stdout)["domains"] if d["type"] == "wound")
    assert wound["source"] == "cellmig-shapes" and wound["dim"] == 2
    assert wound["regions"] == ["wound", "outer", "bottom", "top"] and wound["leading_edges"] == ["wound"]
    schema = json.loads(run_cellmig("schema", env=shapes_env).stdout)
    assert "wound" in [v["title"] for v in schema["properties"]["domain"]["oneOf"]]
    r = run_cellmig("validate", os.path.join(SHAPES, "configs", "wound.yaml"), env=shapes_env)
    assert r.returncode == 0, r.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("domain: {type: wound, length: 100 um, gap: 200 um, symmetry: [outer]}\n")
    r = run_cellmig("validate", str(bad), env=shapes_env)
    assert r.returncode == 2
    assert "domain.gap: the gap (200 um) must be narrower than the length (100 um)" in r.stderr, r.stderr
    assert "domain.symmetry.0: symmetry planes must be straight sides (a wound's: bottom, top)" in r.stderr
    # each sheet (300 um, both ends leading, symmetry on its long sides) spreads as a 300 um strip:
    # its far end moves as the strip's edge (P1 on 10 um triangles vs 1 um intervals: 0.7 % apart)
    (tmp_path / "w.yaml").write_text(WOUND)
    (tmp_path / "s.yaml").write_text(STRIP)
    for name in ("w", "s"):
        r = run_cellmig("run", "-q", "-o", str(tmp_path / name), str(tmp_path / f"{name}.yaml"), env=shapes_env)
        assert r.returncode == 0, r.stderr
    w, s = _last(tmp_path / "w"), _last(tmp_path / "s")
    assert s["disp_right"] == pytest.approx(23.17, rel=2e-3)
    assert w["disp_right"] == pytest.approx(s["disp_right"], rel=0.02)
    assert w["disp_left"] == pytest.approx(-s["disp_right"], rel=0.02)
    assert w["x_centroid"] == pytest.approx(0.0, abs=0.05)         # the two sheets mirror each other
    info = json.load(open(tmp_path / "w" / "run.json"))
    assert info["mesh"]["generator"].endswith("(cellmig-shapes wound)")
    assert info["types"]["domain"]["type"] == "wound" and info["types"]["domain"]["package"] == "cellmig-shapes"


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


def test_gmsh_geo_file(tmp_path):
    geo = tmp_path / "square.geo"
    geo.write_text("""
        SetFactory("OpenCASCADE");
        Rectangle(1) = {0, 0, 0, 100, 40};
        Physical Curve("rim") = {1, 2, 3, 4};
        Physical Surface("sheet") = {1};
        Mesh.MeshSizeMax = 10;
        """)
    mesh = gmsh_io.load(MPI.COMM_WORLD, str(geo), 2)
    assert mesh.boundary_regions == ["rim"] and mesh.cell_regions == ["sheet"]
    lay = FieldLayout(mesh, [Field("c", 1, 2)], [DirichletBC("c", "rim", 1.0)])
    area = mesh.comm.allreduce(float(np.abs(Problem(lay, []).assembler.wdet).sum()) if mesh.ncells else 0.0)
    assert abs(area - 4000.0) < 1e-8
