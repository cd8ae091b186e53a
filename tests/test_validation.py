"""`cellmig validate` finds every mistake of a config in one pass, data files included."""
import textwrap

import pytest

from cellmig.cli import main


def validate(tmp_path, text, capsys, name="c.yaml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    with pytest.raises(SystemExit) as exc:
        main(["validate", str(p)])
    cap = capsys.readouterr()
    return exc.value.code, cap.err, cap.out


def test_every_error_of_a_config_in_one_pass(tmp_path, capsys):
    code, err, _ = validate(tmp_path, """\
        name: four mistakes
        domain: {type: interval, length: 500 um, cells: 100}
        model:
          materail: {type: neo_hookean}
          traction: {type: linear_stiffness, xi: 8 um}
          height: -6 um
        time: {end: 8 h, dt: 60 kPa}
        """, capsys)
    assert code == 2
    assert "Traceback" not in err
    for line, msg in [(4, "model.materail: unknown key; did you mean 'material'?"),
                      (5, "model.traction.xi: expected a "),
                      (6, "model.height: must be > 0 um"),
                      (7, "time.dt: expected a time")]:
        assert f"c.yaml:{line}: {msg}" in err, err
    assert err.count("error:") == 4, err
    assert "4 errors" in err


def test_lowercase_unit_suggests_the_right_case(tmp_path, capsys):
    code, err, _ = validate(tmp_path, "model:\n  material: {type: neo_hookean, mu: 2.5 kpa}\n", capsys)
    assert code == 2
    assert "c.yaml:2: model.material.mu:" in err and "did you mean \"2.5 kPa\"?" in err, err
    code, err, _ = validate(tmp_path, "time: {end: 8 hrs, dt: 60 S}\n", capsys)
    assert 'did you mean "60 s"?' in err, err


def test_a_typed_section_without_type_says_so(tmp_path, capsys):
    code, err, _ = validate(tmp_path, "model:\n  substrate: {E0: 20 kPa, gradient: 57.5 kPa/mm}\n", capsys)
    assert code == 2
    assert "model.substrate: no type: given" in err, err
    assert "type: linear" in err, err
    assert "did you mean 'E'" not in err


def _profile(tmp_path, body):
    (tmp_path / "E.csv").write_text(body)
    return "domain: {type: interval, length: 100 um, cells: 10}\nmodel:\n  substrate: {type: profile, file: E.csv}\n"


def test_substrate_data_file_is_read_by_validate(tmp_path, capsys):
    code, err, _ = validate(tmp_path, _profile(tmp_path, "pos,stiffness\n0,20\n10,30\n"), capsys)
    assert code == 2 and "c.yaml:3: model.substrate.file:" in err and "columns x (um) and E (kPa)" in err, err
    code, err, _ = validate(tmp_path, _profile(tmp_path, "x,E\n0,20\n10,thirty\n20,40\n"), capsys)
    assert code == 2 and "E.csv:3: column E: expected a number, got 'thirty'" in err, err
    assert "Traceback" not in err
    code, err, _ = validate(tmp_path, _profile(tmp_path, "x,E\n0,20\n10,-5\n"), capsys)
    assert code == 2 and "E.csv:3: column E: E must be > 0 kPa, got -5" in err, err
    code, _, out = validate(tmp_path, _profile(tmp_path, "x,E\n-60,20\n60,30\n"), capsys)
    assert code == 0, out


def test_missing_image_is_named_by_validate(tmp_path, capsys):
    code, err, _ = validate(tmp_path, "domain: {type: rectangle, length: 100 um, width: 20 um, cells: [10, 2]}\n"
                            "model:\n  substrate: {type: image, file: nothing.vti}\n", capsys)
    assert code == 2 and "model.substrate.file" in err and "nothing.vti" in err, err
