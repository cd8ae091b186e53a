"""A config, or a run folder, from someone else: it must not run code or write files outside
its run unless the user asked for that on the command line."""
import os

import pytest

from conftest import ENV, PAPER, run_cellmig

SHORT = ["--set", "time.end=10 min", "--set", "output.figures=false"]

RECTANGLE = ('SetFactory("OpenCASCADE");\n'
             'Rectangle(1) = {0, 0, 0, 100, 40};\n'
             'Physical Curve("edge") = {1, 2, 3, 4};\n'
             'Physical Surface("monolayer") = {1};\n')
GMSH_SCENE = "domain: {type: gmsh, file: mesh.geo, cell_size: 20 um, leading_edges: [edge]}\n"


def _gmsh_scene(tmp_path, geo_text):
    (tmp_path / "mesh.geo").write_text(geo_text)
    cfg = tmp_path / "c.yaml"
    cfg.write_text(GMSH_SCENE)
    return cfg


# -- gmsh .geo files --------------------------------------------------------------------

def test_a_geo_with_a_system_call_is_refused_at_validate_and_at_run(tmp_path):
    cfg = _gmsh_scene(tmp_path, RECTANGLE.replace("Physical Curve", 'SystemCall "touch MARK";\nPhysical Curve'))
    for args in (["validate", cfg], ["run", cfg, "-o", tmp_path / "r", "-q", *SHORT]):
        r = run_cellmig(*args, cwd=tmp_path)
        assert r.returncode == 2, (args[0], r.stdout, r.stderr)
        assert "c.yaml:1: domain.file:" in r.stderr and "mesh.geo:3: SystemCall runs a program" in r.stderr, r.stderr
        assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
        assert not (tmp_path / "MARK").exists()
    assert not (tmp_path / "r" / "history.csv").exists()


@pytest.mark.parametrize("line, word", [
    ('Include "other.geo";', "Include reads another file"),
    ('Merge "other.msh";', "Merge reads another file"),
    ('Save "copy.msh";', "Save writes files"),
    ('Print "shot.png";', "Print writes files"),
    ('Printf("%g", 1) >> "/tmp/out.txt";', "Printf writes to a file"),
    ('NonBlockingSystemCall "sleep 100";', "NonBlockingSystemCall runs a program"),
    ("OnelabRun('x', 'y');", "OnelabRun talks to another program"),
    ('CreateDir "d";', "CreateDir writes files"),
    ('S2N["SystemCall"] "touch MARK";', "S2N makes a name from a string"),
    ('Solver.Executable0 = "sh";', "Solver.Executable0 is a Solver option"),
    ('General.AbortOnError = 4;', "General.AbortOnError is a General option"),
    ('Exit;', "Exit ends the process"),
])
def test_geo_commands_beyond_geometry_are_refused(tmp_path, line, word):
    cfg = _gmsh_scene(tmp_path, RECTANGLE + line + "\n")
    r = run_cellmig("validate", cfg, cwd=tmp_path)
    assert r.returncode == 2 and f"mesh.geo:5: {word}" in r.stderr, r.stderr
    assert "a .geo is read only if it is plain geometry (or give a .msh)" in r.stderr


def test_keywords_in_strings_and_comments_are_not_commands(tmp_path):
    """Comments and strings are taken out as gmsh's lexer does: only the real call on line 7 is
    named (and a keyword cannot hide behind a comment: Sys/**/temCall is two names to gmsh too)."""
    geo = ('// SystemCall "touch MARK"; Include "x.geo";\n'
           '/* Merge "a.msh";\n   Save "b.msh"; */\n'
           'Printf("SystemCall, Include and Save are only words here");\n'
           'name = "Merge";  Sys/**/temCall = 1;\n' + RECTANGLE.replace("Physical Curve", 'SystemCall "touch MARK";\nPhysical Curve'))
    cfg = _gmsh_scene(tmp_path, geo)
    r = run_cellmig("validate", cfg, cwd=tmp_path)
    assert r.returncode == 2 and "mesh.geo:8: SystemCall runs a program" in r.stderr, r.stderr
    assert r.stderr.count("error:") == 1, r.stderr
    (tmp_path / "mesh.geo").write_text(geo.replace('SystemCall "touch MARK";\n', ""))
    r = run_cellmig("validate", cfg, cwd=tmp_path)
    assert r.returncode == 0, r.stderr


def test_an_opt_file_beside_the_mesh_is_not_run(tmp_path):
    """gmsh merges FILE.opt beside any file it opens; cellmig opens a private copy."""
    cfg = _gmsh_scene(tmp_path, RECTANGLE)
    (tmp_path / "mesh.geo.opt").write_text('SystemCall "touch OPTMARK";\n')
    r = run_cellmig("run", cfg, "-o", tmp_path / "r", "-q", *SHORT, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert not (tmp_path / "OPTMARK").exists()


# -- solver.petsc_options -----------------------------------------------------------------

def test_config_viewers_cannot_write_outside_the_run(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("mine\n")
    r = run_cellmig("validate", PAPER, "--set", f"solver.petsc_options={{snes_monitor: 'ascii:{victim}'}}")
    assert r.returncode == 2 and "is an absolute path" in r.stderr and "snes_monitor" in r.stderr, r.stderr
    elsewhere = tmp_path / "elsewhere" / "x.txt"
    elsewhere.parent.mkdir()
    for opts in (f"{{ksp_view: ':{elsewhere}'}}", f"{{snes_monitor: 'ascii:{victim}'}}", "{ksp_view: ':../x.txt'}"):
        r = run_cellmig("run", PAPER, "-o", tmp_path / "r", "-q", *SHORT, "--set", f"solver.petsc_options={opts}",
                        cwd=tmp_path)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert victim.read_text() == "mine\n" and not elsewhere.exists() and not (tmp_path / "x.txt").exists()


def test_program_and_code_options_are_refused_from_a_config(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("solver:\n  petsc_options:\n    start_in_debugger: noxterm\n    pc_type: python\n"
                   "    pc_python_type: evil.Precond\n    options_file: other.rc\n    display: ':0'\n"
                   "    ksp_view: 'socket'\n")
    r = run_cellmig("validate", cfg)
    assert r.returncode == 2, r.stderr
    for line, key in [(3, "start_in_debugger"), (4, "pc_type"), (5, "pc_python_type"), (6, "options_file"),
                      (7, "display"), (8, "ksp_view")]:
        assert f"c.yaml:{line}: solver.petsc_options.{key}:" in r.stderr, (key, r.stderr)


def test_a_relative_viewer_file_lands_in_the_run_folder_and_the_command_line_is_free(tmp_path):
    r = run_cellmig("run", PAPER, "-o", tmp_path / "r", "-q", *SHORT,
                    "--set", "solver.petsc_options={ksp_view: ':ksp.txt', snes_monitor: 'ascii:monitor.txt'}",
                    cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "KSP Object" in (tmp_path / "r" / "ksp.txt").read_text()
    assert "SNES Function norm" in (tmp_path / "r" / "monitor.txt").read_text()
    assert not (tmp_path / "ksp.txt").exists() and not (tmp_path / "monitor.txt").exists()
    # the user's own command line may write anywhere, as in any PETSc program
    anywhere = tmp_path / "mine" / "view.txt"
    anywhere.parent.mkdir()
    r = run_cellmig("run", PAPER, "-o", tmp_path / "r2", "-q", *SHORT, "-ksp_view", f":{anywhere}", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "KSP Object" in anywhere.read_text()


# -- plugins: ------------------------------------------------------------------------------

def test_plugins_this_is_not_imported_unless_allowed(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("plugins: [this]\n")
    r = run_cellmig("validate", cfg)
    assert r.returncode == 2 and "Zen of Python" not in r.stdout + r.stderr
    assert ("c.yaml:1: plugins.0: 'this' is not an installed cellmig plugin package; importing it runs its code: "
            "pass --allow-plugin this if you trust it") in r.stderr, r.stderr
    r = run_cellmig("validate", cfg, "--allow-plugin", "this")
    assert r.returncode == 0 and "The Zen of Python" in r.stdout, r.stderr


def test_a_module_beside_the_config_is_not_imported_under_python_m_cellmig(tmp_path):
    (tmp_path / "beside.py").write_text("open('MARK', 'w').write('imported')\n")
    (tmp_path / "c.yaml").write_text("plugins: [beside]\n")
    env = {k: v for k, v in ENV.items() if k != "PYTHONPATH"}
    if os.environ.get("PYTHONPATH"):      # the tree under test, never the config's folder
        env["PYTHONPATH"] = os.environ["PYTHONPATH"]
    for extra in ([], ["--allow-plugin", "beside"]):
        r = run_cellmig("validate", "c.yaml", *extra, cwd=tmp_path, env=env, timeout=120)
        assert r.returncode == 2 and not (tmp_path / "MARK").exists(), (extra, r.stdout, r.stderr)
    # allowed, but the current directory is not on sys.path: the module is not found, and said so
    assert "No module named 'beside'" in r.stderr and "PYTHONPATH=." in r.stderr, r.stderr


def test_restart_of_a_shared_folder_does_not_import_its_plugin_modules(tmp_path):
    d = tmp_path / "shared"
    run_cellmig("run", PAPER, "-o", d, "-q", *SHORT, check=True)
    (tmp_path / "planted.py").write_text(f"open({str(tmp_path / 'MARK')!r}, 'w').write('imported')\n")
    resolved = d / "config.resolved.yaml"
    resolved.write_text("plugins: [planted]\n" + resolved.read_text().replace("plugins: []\n", ""))
    env = dict(ENV, PYTHONPATH=os.pathsep.join(p for p in (str(tmp_path), os.environ.get("PYTHONPATH")) if p))
    r = run_cellmig("restart", d, "--until", "20 min", "-q", env=env)
    assert r.returncode == 2 and not (tmp_path / "MARK").exists(), r.stderr
    assert "config.resolved.yaml:1: plugins.0: 'planted' is not an installed cellmig plugin package" in r.stderr
    r = run_cellmig("validate", resolved, "--allow-plugin", "planted", env=env)
    assert (tmp_path / "MARK").exists(), r.stderr


def test_sweep_workers_import_the_modules_the_user_allowed(tmp_path):
    (tmp_path / "mylaw.py").write_text(
        "from cellmig.materials.neohookean import NeoHookean\nfrom cellmig.registries import MATERIALS\n\n"
        "@MATERIALS.register('my_law', source='mylaw')\nclass MyLaw(NeoHookean):\n    '''neo-Hookean'''\n")
    cfg = tmp_path / "c.yaml"
    cfg.write_text("plugins: [mylaw]\ndomain: {type: interval, cells: 20}\nmodel:\n  material: {type: my_law}\n"
                   "time: {end: 2 min}\noutput: {fields: false, figures: false}\n")
    env = dict(ENV, PYTHONPATH=os.pathsep.join(p for p in (str(tmp_path), os.environ.get("PYTHONPATH")) if p))
    args = ["sweep", cfg, "-o", tmp_path / "S", "--param", "model.material.mu=2 kPa,3 kPa", "-j", "2"]
    r = run_cellmig(*args, env=env)
    assert r.returncode == 2 and "pass --allow-plugin mylaw" in r.stderr, r.stderr
    r = run_cellmig(*args, "--allow-plugin", "mylaw", env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    summary = (tmp_path / "S" / "summary.csv").read_text()
    assert summary.count("completed") == 2, summary


# -- what the folder a run starts in may set: PETSc's start-up files (review P5) ------------------

def test_a_petscrc_in_the_current_folder_is_not_read_but_the_users_own_is(tmp_path):
    here, home = tmp_path / "shared", tmp_path / "home"
    here.mkdir()
    home.mkdir()
    (here / ".petscrc").write_text(f"-snes_monitor ascii:{tmp_path / 'x.txt'}\n")
    (here / "petscrc").write_text(f"-ksp_view ascii:{tmp_path / 'y.txt'}\n")
    (home / ".petscrc").write_text(f"-snes_converged_reason ascii:{tmp_path / 'mine.txt'}\n")
    env = dict(ENV, HOME=str(home))
    r = run_cellmig("run", PAPER, "-o", tmp_path / "r", *SHORT, ranks=2, env=env, cwd=here)
    assert r.returncode == 0, r.stderr
    assert not (tmp_path / "x.txt").exists() and not (tmp_path / "y.txt").exists()
    said = [line for line in r.stderr.splitlines() if "was not read" in line]
    assert len(said) == 2 and "./.petscrc" in said[0] and "./petscrc" in said[1], r.stderr
    assert "on the command line" in said[0]
    assert "converged" in (tmp_path / "mine.txt").read_text()        # ~/.petscrc is the user's own
    # PETSC_OPTIONS wins over ~/.petscrc, as in PETSc; sweep workers read the folder's files no more
    env["PETSC_OPTIONS"] = f"-snes_converged_reason ascii:{tmp_path / 'env.txt'}"
    r = run_cellmig("sweep", PAPER, "-o", tmp_path / "S", *SHORT, "--param", "model.substrate.E=20 kPa,30 kPa",
                    "-j", "2", env=env, cwd=here)
    assert r.returncode == 0, r.stderr
    assert "converged" in (tmp_path / "env.txt").read_text()
    assert not (tmp_path / "x.txt").exists() and not (tmp_path / "y.txt").exists()



# -- a config's viewers and cellmig's own files in the run folder (review P6) ---------------------

def test_config_viewers_cannot_overwrite_cellmigs_files_or_ones_already_in_the_folder(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("solver:\n  petsc_options:\n    snes_monitor: 'ascii:run.json'\n    ksp_view: ':history.csv'\n"
                   "    ksp_monitor: ':.cellmig.lock'\n    snes_view: ':./fields/fields_000001.vtu'\n")
    r = run_cellmig("validate", cfg)
    assert r.returncode == 2, r.stderr
    for line, key in [(3, "snes_monitor"), (4, "ksp_view"), (5, "ksp_monitor"), (6, "snes_view")]:
        assert f"c.yaml:{line}: solver.petsc_options.{key}:" in r.stderr, (key, r.stderr)
    assert r.stderr.count("is one of cellmig's own files in the run folder") == 4, r.stderr
    # a file beside the run (--force writes beside it) is not a viewer's to overwrite
    run = tmp_path / "r"
    run.mkdir()
    (run / "thesis.tex").write_text("mine\n")
    r = run_cellmig("run", PAPER, "-o", run, "--force", "-q", *SHORT,
                    "--set", "solver.petsc_options={ksp_view: ':thesis.tex'}")
    assert r.returncode == 2 and "'thesis.tex' was in the run folder before this run" in r.stderr, r.stderr
    assert r.stderr.startswith("error: solver.petsc_options.ksp_view:") and len(r.stderr.strip().splitlines()) == 1
    assert (run / "thesis.tex").read_text() == "mine\n"
    # the run's own viewer file, written again by its restart, is the run's
    opts = ["--set", "solver.petsc_options={ksp_view: ':ksp.txt'}", "--set", "output.checkpoint_every=5"]
    run_cellmig("run", PAPER, "-o", tmp_path / "r2", "-q", *SHORT, *opts, check=True)
    assert "ksp.txt" in (tmp_path / "r2" / "run.json").read_text()
    run_cellmig("restart", tmp_path / "r2", "--until", "20 min", "-q", check=True)
    assert "KSP Object" in (tmp_path / "r2" / "ksp.txt").read_text()

# -- a .geo that changes the process environment; where a --set's file is named (review P8) ------

@pytest.mark.parametrize("line, word", [('SetEnv("OMP_NUM_THREADS", "64");', "SetEnv changes the process environment"),
                                        ('home = GetEnv("HOME");', "GetEnv reads the process environment")])
def test_a_geo_that_sets_or_reads_the_environment_is_refused(tmp_path, line, word):
    """The environment outlives the mesh: programs started later (solvers, compilers) inherit it."""
    cfg = _gmsh_scene(tmp_path, RECTANGLE + line + "\n")
    for args in (["validate", cfg], ["run", cfg, "-o", tmp_path / "r", "-q", *SHORT]):
        r = run_cellmig(*args, cwd=tmp_path)
        assert r.returncode == 2 and f"mesh.geo:5: {word}" in r.stderr, r.stderr
    assert not (tmp_path / "r" / "history.csv").exists()


@pytest.mark.parametrize("given", ["model.substrate={type: profile, file: FILE}",
                                   "model={substrate: {type: profile, file: FILE}}"])
def test_a_fifo_or_device_given_by_set_is_named_as_set(tmp_path, given):
    fifo = tmp_path / "profile.csv"
    os.mkfifo(fifo)
    for target in (fifo, "/dev/zero"):
        r = run_cellmig("validate", PAPER, "--set", given.replace("FILE", str(target)), timeout=20)
        assert r.returncode == 2, r.stderr
        assert r.stderr.startswith("error: --set: model.substrate.file: file "), r.stderr
        assert "not a regular file" in r.stderr and os.path.basename(PAPER) not in r.stderr, r.stderr
