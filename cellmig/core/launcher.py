"""Whether an MPI launcher (mpiexec, mpirun, srun) started this process, from what it puts
into its processes' environment (before MPI is initialised)."""
from __future__ import annotations

import os

# set by a launcher in each process it starts (Open MPI, MPICH/Hydra, PMI/PMIx, Slurm's srun)
LAUNCHER_VARS = ("OMPI_COMM_WORLD_SIZE", "OMPI_COMM_WORLD_RANK", "PMIX_RANK", "PMI_RANK", "PMI_SIZE",
                 "HYDRA_CONTROL_FD", "MPI_LOCALNRANKS", "SLURM_STEP_ID")
# the process's rank, by launcher
RANK_VARS = ("OMPI_COMM_WORLD_RANK", "PMIX_RANK", "PMI_RANK", "SLURM_PROCID")
# what a local worker of ours must not inherit (it would take itself for the launcher's
# rank and fail in MPI_Init): every variable of these families, but the two we set ourselves
INHERITED_PREFIXES = ("OMPI_", "PMIX_", "PMI_", "HYDRA_", "I_MPI_HYDRA", "MPIR_")
INHERITED_NAMES = ("MPI_LOCALNRANKS", "MPI_LOCALRANKID")
KEEP = ("OMPI_ALLOW_RUN_AS_ROOT", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM")


def launched(environ=os.environ) -> bool:
    """True where a launcher started this process."""
    return any(k in environ for k in LAUNCHER_VARS)


def launcher_rank(environ=os.environ) -> int:
    """This process's rank as its launcher set it (0 without a launcher)."""
    if launched(environ):
        for k in RANK_VARS:
            if environ.get(k, "").isdigit():
                return int(environ[k])
    return 0


def forget_launcher(environ=os.environ) -> None:
    """Remove what a launcher set (a local worker of ours is a process of its own)."""
    for k in list(environ):
        if (k.startswith(INHERITED_PREFIXES) and k not in KEEP) or k in INHERITED_NAMES:
            del environ[k]
