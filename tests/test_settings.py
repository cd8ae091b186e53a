"""The typed view of a resolved config (cellmig/config/settings.py): each default written once,
in the schema's Param table, and a read-only view of the config the run uses."""
import dataclasses

import pytest

from cellmig.config import load_config
from cellmig.config.schema import SCHEMA
from cellmig.config.settings import PLAIN, section, settings


def test_the_default_scene_reads_as_the_paper_scheme_with_its_types():
    cfg, _ = load_config(None)
    s = settings(cfg)
    assert (s.time.end, s.time.dt, s.time.method, s.time.order) == (28800.0, 60.0, "beuler", 2)
    assert type(s.time.end) is float and type(s.solver.snes_max_it) is int and type(s.output.figures) is bool
    assert s.discretisation.degree == 1 and s.output.profile_points == 201


def test_a_resolved_config_and_its_view_agree_on_every_key():
    cfg, _ = load_config(None, ["time.method=bdf", "time.order=3", "solver.snes_rtol=1e-8"])
    for name in PLAIN:
        view = dataclasses.asdict(section(cfg, name))
        assert view == cfg[name], name
    assert settings(cfg).time.order == 3 and settings(cfg).solver.snes_rtol == 1e-8


def test_a_hand_built_config_gets_the_tables_defaults():
    s = settings({"time": {"dt": 30}})
    assert s.time.dt == 30.0 and type(s.time.dt) is float
    for name in PLAIN:
        for key, p in SCHEMA[name].items():
            if name == "time" and key == "dt":
                continue
            assert getattr(getattr(s, name), key) == p.default, f"{name}.{key}"


def test_the_view_is_read_only_and_its_mappings_are_copies():
    cfg, _ = load_config(None)
    s = settings(cfg)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.time.dt = 1.0
    with pytest.raises(AttributeError):
        s.time = None
    s.solver.petsc_options["ksp_type"] = "gmres"
    assert SCHEMA["solver"]["petsc_options"].default == {} and cfg["solver"]["petsc_options"] == {}


def test_what_the_user_gave_is_beside_the_config_not_inside_it():
    from conftest import PAPER
    from cellmig.config import load_with_given
    cfg, _, given = load_with_given(PAPER, ["time.dt=30 s"])
    assert {"time.dt", "domain.cells", "time.method"} <= given and "time.order" not in given
    assert not any(k.startswith("_") for k in cfg)
    assert cfg == load_config(PAPER, ["time.dt=30 s"])[0]
