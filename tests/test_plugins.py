"""The plugin mechanism: entry points, broken and incompatible plugins, config-named modules,
and cellmig without the plugin package."""
import json
import os
import subprocess
import sys
import textwrap

import pytest
from conftest import ENV, PAPER, ROOT, run_cellmig



def fake_distribution(tmp_path, name, module_src, entry_points):
    """An installed distribution on a PYTHONPATH folder: a module and its entry points."""
    site = tmp_path / "site"
    site.mkdir(exist_ok=True)
    mod = name.replace("-", "_")
    (site / f"{mod}.py").write_text(textwrap.dedent(module_src))
    info = site / f"{mod}-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(textwrap.dedent(entry_points))
    return dict(ENV, PYTHONPATH=str(site))


def test_broken_plugin_is_reported_and_the_rest_works(tmp_path):
    env = fake_distribution(tmp_path, "broken-lab", "raise ImportError('this plugin is broken on purpose')\n",
                            "[cellmig.materials]\nbroken_law = broken_lab:Law\n")
    r = run_cellmig("plugins", env=env)
    assert r.returncode == 0
    assert "broken_law" in r.stdout and "FAILED to load from broken-lab" in r.stdout
    assert "neo_hookean" in r.stdout
    r = run_cellmig("run", PAPER, "-q", "-o", str(tmp_path / "ok"), "--set", "time.end=10 min", env=env)
    assert r.returncode == 0, r.stderr                          # a run that does not ask for it goes on
    cfg = tmp_path / "c.yaml"
    cfg.write_text("model:\n  material: {type: broken_law}\n")
    r = run_cellmig("validate", str(cfg), env=env)
    assert r.returncode == 2
    assert "c.yaml:2: model.material.type: material type 'broken_law' is provided by broken-lab, which failed to load" in r.stderr
    assert "broken on purpose" in r.stderr and "Traceback" not in r.stderr


def test_incompatible_plugin_api_gets_a_clear_message(tmp_path):
    env = fake_distribution(tmp_path, "future-lab", """
        from cellmig.materials.neohookean import NeoHookean
        class Law(NeoHookean):
            plugin_api = 99
        """, "[cellmig.materials]\nfuture_law = future_lab:Law\n")
    cfg = tmp_path / "c.yaml"
    cfg.write_text("model:\n  material: {type: future_law}\n")
    r = run_cellmig("validate", str(cfg), env=env)
    assert r.returncode == 2
    assert "written for cellmig plugin API 99; this cellmig has API 1" in r.stderr


def test_config_named_module_registers_a_law(tmp_path):
    lab = tmp_path / "lab"
    lab.mkdir()
    (lab / "__init__.py").write_text("")
    (lab / "laws.py").write_text(textwrap.dedent("""
        from cellmig.core.registry import Param
        from cellmig.registries import MATERIALS
        from cellmig.materials.neohookean import NeoHookean

        @MATERIALS.register("stiff_neo_hookean", source="lab.laws")
        class Stiff(NeoHookean):
            '''neo-Hookean at twice the modulus'''
            params = (Param("mu", "kPa", 5.0, minimum=0.0, exclusive_minimum=True),)
        """))
    cfg = tmp_path / "c.yaml"
    cfg.write_text("plugins: [lab.laws]\nmodel:\n  material: {type: stiff_neo_hookean, mu: 4 kPa}\ntime: {end: 10 min}\n")
    env = dict(ENV, PYTHONPATH=str(tmp_path))
    r = run_cellmig("run", str(cfg), "-q", "-o", str(tmp_path / "run"), "--allow-plugin", "lab.laws", env=env)
    assert r.returncode == 0, r.stderr
    resolved = (tmp_path / "run" / "config.resolved.yaml").read_text()
    assert "stiff_neo_hookean" in resolved and "4 kPa" in resolved
    cfg.write_text("plugins: [lab.no_such_module]\n")
    r = run_cellmig("validate", str(cfg), "--allow-plugin", "lab", env=env)
    assert r.returncode == 2 and "c.yaml:1: plugins.0: cannot import plugin module 'lab.no_such_module'" in r.stderr


@pytest.mark.slow
@pytest.mark.alone      # uninstalls cellmig-lab for a while: no other test may run meanwhile
def test_without_the_lab_package_cellmig_works_and_names_it(tmp_path):
    pip = [sys.executable, "-m", "pip", "-q"]
    subprocess.run(pip + ["uninstall", "-y", "cellmig-lab"], check=True, capture_output=True)
    try:
        r = run_cellmig("run", PAPER, "-q", "-o", str(tmp_path / "run"), "--set", "time.end=10 min", env=ENV)
        assert r.returncode == 0, r.stderr
        r = run_cellmig("validate", os.path.join(ROOT, "plugins", "cellmig-lab", "configs", "maxwell_strip.yaml"), env=ENV)
        assert r.returncode == 2
        assert "maxwell_strip.yaml:7: model.material.type: material type 'maxwell_neo_hookean' is provided by the package cellmig-lab" in r.stderr
        assert "not installed" in r.stderr
    finally:
        subprocess.run(pip + ["install", "--no-deps", "--no-build-isolation", "-e", os.path.join(ROOT, "plugins", "cellmig-lab")],
                       check=True, capture_output=True)
    r = run_cellmig("plugins", "--json", env=ENV)
    assert any(d["type"] == "maxwell_neo_hookean" and d["source"] == "cellmig-lab" for d in json.loads(r.stdout)["materials"])
