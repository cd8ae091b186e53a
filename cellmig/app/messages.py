"""What the application says: one line per message on rank 0, config errors, loading a config."""
from __future__ import annotations

import sys

EXIT_CONFIG = 2


def rank() -> int:
    """This process's rank in MPI.COMM_WORLD, without initialising MPI for it (a command that
    needs no MPI, such as `validate`, starts faster): the launcher's word until MPI is up."""
    if "mpi4py.MPI" not in sys.modules:
        from cellmig.core.launcher import launcher_rank
        return launcher_rank()
    try:
        from mpi4py import MPI
        return MPI.COMM_WORLD.Get_rank()
    except Exception:  # pragma: no cover
        return 0


def say(msg, err=False):
    if rank() == 0:
        try:
            print(msg, file=sys.stderr if err else sys.stdout, flush=True)
        except BrokenPipeError:     # `cellmig ... | head`: the reader has what it wanted
            pass


def config_error(exc) -> int:
    """Print every error of a ConfigError (one line each, then their count); exit status 2."""
    errors = getattr(exc, "errors", None) or [exc]
    for e in errors:
        say(f"error: {e}", err=True)
    if len(errors) > 1:
        say(f"{errors[0].filename}: {len(errors)} errors", err=True)
    return EXIT_CONFIG


def load(path, sets):
    """(config, its text, the keys the user gave): config.load_with_given, or exit status 2
    after the errors' lines."""
    from cellmig.config import ConfigError, load_with_given
    try:
        return load_with_given(path, sets)
    except ConfigError as exc:
        raise SystemExit(config_error(exc))
