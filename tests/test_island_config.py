"""configs/island_1mm.yaml is the scene issue 11 asks for: a 1 mm circular island (membrane),
a clipped gradient, hypothesis (i), 8 h, the mesh finer than the polarisation boundary layer
at the edge (its thinnest, the first step's: sqrt(κ Δt)). Its run (217 s on 2 ranks) and its
mesh convergence are measured in benchmarks/studies/island_1mm.py (docs/solvers.md)."""
import math
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_island_config_is_the_scene_and_resolves_the_edge_layer():
    from cellmig.config import load_config
    cfg, _ = load_config(os.path.join(ROOT, "configs", "island_1mm.yaml"), [])
    dom, model, time = cfg["domain"], cfg["model"], cfg["time"]
    assert dom["type"] == "disc" and 2 * float(dom["radius"]) >= 1000.0
    assert model["reduction"]["type"] == "membrane"
    assert model["substrate"]["type"] == "clipped_linear"
    flow = model["flow_rule"]
    assert float(flow["gamma"]) > 0 and float(model.get("traction", {}).get("xi", 0.0) or 0.0) == 0.0
    assert float(time["end"]) == 8 * 3600
    ell = math.sqrt(float(flow["kappa"]) * float(time["dt"]))
    assert float(dom["cell_size"]) < ell
