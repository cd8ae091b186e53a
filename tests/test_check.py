"""`cellmig check`: every term a type takes part in, also those off at default parameters,
and types registered by a module (`--plugin`)."""
import os
import textwrap

from conftest import ENV, run_cellmig

FLOW = """
    import numpy as np
    from cellmig.core.registry import Param
    from cellmig.physics.flow_rules import DiffusionDurotaxis
    from cellmig.core.terms import Contribution
    from cellmig.physics.terms import FlowTerm
    from cellmig.registries import FLOW_RULES

    class Drag(FlowTerm):
        '''alpha |p|^2 p: a cubic damping of the polarisation'''
        def __init__(self, alpha, u, p, measure, wrong=False):
            super().__init__(u, p, measure)
            self.alpha, self.wrong = alpha, wrong

        def evaluate(self, s, jacobian):
            out = Contribution()
            F, J, Finv, m, dm = self.measure_at(s)
            p = s.values[self.p]                                   # (c, q, n)
            n2 = (p * p).sum(-1)
            out.add("f0", self.p, self.alpha * (m * n2)[..., None] * p)
            if jacobian:
                g = self.alpha * m[..., None, None] * (n2[..., None, None] * np.eye(p.shape[-1])
                                                      + (1 if self.wrong else 2) * np.einsum("cqi,cqj->cqij", p, p))
                out.add_g(self.p, self.p, "g0", g)                 # (c, q, n, n)
                if self.u:                                         # m depends on F = I + grad u
                    out.add_g(self.p, self.u, "g1", self.alpha * np.einsum("cqi,cqkl->cqikl", n2[..., None] * p, dm))
            return out

    @FLOW_RULES.register("cubic_drag", source="my_flows")
    class CubicDrag(DiffusionDurotaxis):
        '''diffusion, durotaxis and a cubic drag'''
        params = DiffusionDurotaxis.params + (Param("alpha", "1/s", 1e-3, minimum=0.0),
                                              Param("wrong", None, False, kind="bool"))
        def terms(self, substrate, u="u", p="p", measure=None):
            return super().terms(substrate, u, p, measure) + [Drag(self.alpha, u, p, measure, self.wrong)]
    """


def check(tmp_path, *args):
    (tmp_path / "my_flows.py").write_text(textwrap.dedent(FLOW))
    env = dict(ENV, PYTHONPATH=str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return run_cellmig("check", *args, env=env)


def test_check_a_type_registered_by_a_module(tmp_path):
    r = check(tmp_path, "--plugin", "my_flows", "cubic_drag", "--dim", "1", "--dim", "2")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "ok   1D Drag" in r.stdout and "ok   2D Drag" in r.stdout
    # gamma is 0 by default, which leaves the durotactic term out: the checker switches it on
    assert "ok   1D Durotaxis" in r.stdout, r.stdout
    assert "gamma" in r.stdout and "switched on" in r.stdout


def test_check_finds_a_wrong_tangent_in_a_module_type(tmp_path):
    (tmp_path / "my_flows.py").write_text(textwrap.dedent(FLOW).replace('Param("wrong", None, False', 'Param("wrong", None, True'))
    env = dict(ENV, PYTHONPATH=str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = run_cellmig("check", "--plugin", "my_flows", "cubic_drag", "--dim", "1", env=env)
    assert r.returncode == 1 and "FAIL 1D Drag" in r.stdout, r.stdout


def test_check_an_unimportable_plugin_module_is_a_clear_error(tmp_path):
    r = check(tmp_path, "--plugin", "no_such_module_here", "cubic_drag")
    assert r.returncode == 2 and "cannot import plugin module 'no_such_module_here'" in r.stderr
    assert "Traceback" not in r.stderr


def test_check_switches_on_terms_that_defaults_leave_out():
    from cellmig.model.checking import terms_of
    from cellmig.physics.flow_rules import DiffusionDurotaxis
    from cellmig.registries import FLOW_RULES
    FLOW_RULES.register("durotaxis_off_by_default", source="tests")(type("Off", (DiffusionDurotaxis,), {}))
    names = [type(t).__name__ for _, t in terms_of("durotaxis_off_by_default", (1,))]
    assert "Durotaxis" in names
