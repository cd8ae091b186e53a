"""The reduction interface (cellmig/physics/reductions.py): the scene builder, the
diagnostics, the momentum term and the checker ask the reduction, never its name, its
`mixed`-ness or the dimension; plugins use no private cellmig name."""
import os
import re

import numpy as np
import pytest

from cellmig.physics.reductions import Membrane, Reduction, Solid, Strip

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PKG = os.path.join(ROOT, "cellmig")
BUILTIN = ("strip", "membrane", "solid")


def _sources(top, skip=()):
    for d, _, files in os.walk(top):
        for f in files:
            path = os.path.join(d, f)
            if f.endswith(".py") and not any(os.path.relpath(path, top).startswith(s) for s in skip):
                yield path, open(path, encoding="utf-8").read()


def _code_lines(text):
    """Lines without comments and docstrings (a rough cut: triple-quoted blocks dropped)."""
    text = re.sub(r'"""[\s\S]*?"""', "", text)
    return [(i, ln.split("#")[0]) for i, ln in enumerate(text.splitlines(), 1)]


def test_no_branch_on_a_builtin_reduction_name_outside_its_module():
    names = "|".join(BUILTIN)
    pat = re.compile(rf"""(==|!=)\s*["']({names})["']|["']({names})["']\s*(==|!=)|\bin\s*[(\[{{]\s*["']({names})["']""")
    hits = [f"{os.path.relpath(p, ROOT)}:{i}: {ln.strip()}"
            for p, text in _sources(PKG, skip=("physics/reductions.py",))
            for i, ln in _code_lines(text) if pat.search(ln)]
    assert not hits, "\n".join(hits)


def test_no_mixed_or_dimension_branches_outside_the_reductions():
    """`.mixed` is gone; users of the reductions (everything but the generic core, which is
    dimension-generic FE code, the config schema and the domains, whose cell counts per axis
    are their geometry) have no branch on the dimension."""
    mixed = re.compile(r"\.mixed\b")
    dim = re.compile(r"\bdim\b\s*(==|!=|>=|<=|>|<)\s*\d|\d\s*(==|!=)\s*\w*\.?dim\b")
    hits = []
    for p, text in _sources(PKG, skip=("physics/reductions.py",)):
        rel = os.path.relpath(p, PKG)
        for i, ln in _code_lines(text):
            if mixed.search(ln) or (dim.search(ln) and not rel.startswith(("core", "config", "domains"))):
                hits.append(f"cellmig/{rel}:{i}: {ln.strip()}")
    assert not hits, "\n".join(hits)


def test_plugins_import_no_private_cellmig_name():
    """No `_name` of cellmig in plugins/: `from cellmig.x import _y`, `cellmig.x._y`, or a
    private module `cellmig._x`."""
    pat = re.compile(r"from\s+cellmig[\w.]*\s+import\s+\(?[^)\n]*\b_\w+|\bcellmig(\.\w+)*\._\w+")
    hits = [f"{os.path.relpath(p, ROOT)}:{i}: {ln.strip()}"
            for p, text in _sources(os.path.join(ROOT, "plugins"))
            for i, ln in enumerate(text.splitlines(), 1) if pat.search(ln)]
    assert not hits, "\n".join(hits)


def test_the_grep_finds_what_it_looks_for():
    """The patterns above are not vacuous: they catch the code they forbid."""
    assert re.search(r"\.mixed\b", "if parts.reduction.mixed:")
    names = "|".join(BUILTIN)
    pat = re.compile(rf"""(==|!=)\s*["']({names})["']""")
    assert pat.search('if red == "strip":')
    priv = re.compile(r"from\s+cellmig[\w.]*\s+import\s+\(?[^)\n]*\b_\w+|\bcellmig(\.\w+)*\._\w+")
    assert priv.search("from cellmig.physics.terms import _kinematics")
    assert not priv.search("from cellmig.physics.terms import Momentum")


def test_the_base_is_abstract_where_a_reduction_must_decide():
    r = Reduction()
    for call in (lambda: r.contact(np.eye(1)[None]), lambda: r.stress_at(None, None),
                 lambda: r.momentum(None, None, None, False, {}, 1.0, "u", "Pi")):
        with pytest.raises(NotImplementedError):
            call()


def test_fields_conditions_and_start_values_come_from_the_reduction():
    from cellmig.materials.neohookean import NeoHookean
    assert [(f.name, f.ncomp, f.degree) for f in Membrane().fields(2)] == [("u", 2, 2), ("p", 2, 2)]
    assert [(f.name, f.ncomp, f.degree) for f in Solid().fields(2)] == [("u", 3, 2), ("p", 3, 2), ("Pi", 1, 1)]
    assert Solid().fields(2, 2)[2].degree == 2
    own = Solid().own_conditions()
    assert [(b.field, b.region, list(b.components)) for b in own] == [("u", "bottom", [2]), ("p", "bottom", [2]),
                                                                       ("p", "top", [2])]
    assert Strip().own_conditions() == [] and Strip().constrained_regions() == []
    assert Solid().initial_values(NeoHookean(mu=2.5)) == {"Pi": pytest.approx(2.5)}
    assert Solid().discretisation_warnings({"u": 1, "Pi": 1}) and not Solid().discretisation_warnings({"u": 2, "Pi": 1})


def test_a_reduction_outside_cellmig_changes_the_scene_without_editing_it():
    """A subclass with its own conditions and reference weight: the scene builder and the
    summary use them (what a plugin reduction relies on)."""
    from cellmig.config import load_config
    from cellmig.core.fields import DirichletBC
    from cellmig.model.simulation import Simulation

    class PinnedStrip(Strip):
        def own_conditions(self):
            return [DirichletBC("u", "left", 0.0)]

        def weight(self, X):
            return 2.0 * np.ones(X.shape[:-1])

    cfg, _ = load_config(None, ["domain.cells=20", "time.end=10 min", "time.dt=5 min"])
    sim = Simulation(cfg, None)
    sim.parts.reduction.__class__ = PinnedStrip          # the same scene, the subclass's answers
    from cellmig.model.parts import conditions
    bcs = conditions(sim.mesh, cfg["domain"], sim.parts)
    assert any(b.field == "u" and b.region == "left" for b in bcs)
    s = sim.summary()
    assert s["area"] == pytest.approx(2.0 * 500.0, rel=1e-12)


def test_a_reduction_refuses_a_parameter_it_does_not_have():
    """A misspelt keyword is an error, not the default silently (like domains and energy laws)."""
    from cellmig.physics.reductions import Solid
    assert Solid(loading="basal").loading == "basal"
    with pytest.raises(TypeError, match="loadng"):
        Solid(loadng="basal")


def test_check_names_the_kind_of_a_type_without_terms():
    """`cellmig check disc`: a domain is registered but has no tangents to check; say so."""
    from cellmig.model.checking import reduction_for
    with pytest.raises(KeyError, match="'disc' is one of the domains"):
        reduction_for("disc", 2)
    with pytest.raises(KeyError, match="no registered type 'no_such_type'"):
        reduction_for("no_such_type", 2)
