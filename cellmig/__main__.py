"""`python -m cellmig ...`: the `cellmig` command (also `python -m mpi4py.futures -m cellmig sweep ...`)."""
from cellmig.cli import main

if __name__ == "__main__":
    main()
