"""`python -m cellmig ...`: the `cellmig` command (also `python -m mpi4py.futures -m cellmig sweep ...`)."""
from cellmig.config import trust

# `python -m` put the current directory first on sys.path, where a module beside a config
# (or a shared run folder) would be imported by name; mpi4py.futures' workers run this
# module too (as __mp_main__), so they drop it as well
trust.drop_cwd_from_path()

from cellmig.cli import main  # noqa: E402

if __name__ == "__main__":
    main()
