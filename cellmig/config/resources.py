"""What a scene will need of the machine, estimated at validate from the resolved config.

A run's memory grows with its unknowns: the assembly arrays, the Jacobian, the
preconditioner (or the factorisation) all scale with them. `estimate(cfg)` counts the
unknowns without meshing (the domain type's `node_count(degree)` times each field's
components, from the reduction's `fields`) and multiplies them by BYTES_PER_UNKNOWN of the
mesh's dimension: a LOWER bound of what was measured (docs/solvers.md "Measured", and
docs/config-reference.md "Memory"), so that the refusal below never stops a scene that
would run. `check(cfg)` refuses a scene whose estimate exceeds the memory of the host it
would run on (MemTotal of /proc/meminfo, shared by the ranks on that host), with one line
naming the estimate; where the node count or the machine's memory is unknown, nothing is
refused.
"""
from __future__ import annotations

import os

# bytes per unknown, by mesh dimension: below every measured peak (all ranks) per unknown, so
# that an estimate never refuses what runs; the measurements are in docs/solvers.md, "Memory
# at validate"
BYTES_PER_UNKNOWN = {1: 1.5e3, 2: 6.0e3, 3: 25.0e3}


def unknowns(cfg: dict) -> float | None:
    """About how many unknowns the scene's mesh carries (None: unknown before meshing)."""
    from cellmig.domains import domain_of
    from cellmig.registries import REDUCTIONS
    dom, model = cfg.get("domain"), cfg.get("model") or {}
    red = model.get("reduction")
    if not dom or not red:
        return None
    domain = domain_of(dom)
    params = {k: v for k, v in red.items() if k != "type"}
    fields = REDUCTIONS.get(red["type"])(**params).fields(int(cfg["discretisation"]["degree"] or 1),
                                                          cfg["discretisation"].get("pressure_degree"))
    total = 0.0
    for f in fields:
        nodes = domain.node_count(int(f.degree))
        if nodes is None:
            return None
        total += nodes * int(f.ncomp)
    return total


def host_memory() -> float | None:
    """This host's physical memory in bytes (MemTotal), or None where /proc/meminfo is not there."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemTotal:"):
                    return float(line.split()[1]) * 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


def ranks_share() -> float:
    """The fraction of the run's ranks on this host: the launcher's local size over the world
    size where it says (Open MPI, MPICH), else 1 (every rank here). Read from the environment,
    not by a collective, so that every rank decides alone and alike."""
    env = os.environ
    for local, world in (("OMPI_COMM_WORLD_LOCAL_SIZE", "OMPI_COMM_WORLD_SIZE"), ("MPI_LOCALNRANKS", "PMI_SIZE")):
        try:
            n, size = int(env[local]), int(env[world])
        except (KeyError, ValueError):
            continue
        if 0 < n <= size:
            return n / size
    return 1.0


def _human(nbytes: float) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{nbytes / 1e3:.3g} kB"


def estimate(cfg: dict, dim: int) -> tuple[float, float] | None:
    """(unknowns, bytes) of the scene, or None where the mesh is not known before meshing."""
    n = unknowns(cfg)
    if n is None:
        return None
    return n, n * BYTES_PER_UNKNOWN.get(int(dim), BYTES_PER_UNKNOWN[3])


def too_large(cfg: dict, dim: int) -> str | None:
    """The refusal's message where the scene cannot fit this host's memory, else None."""
    est = estimate(cfg, dim)
    mem = host_memory()
    if est is None or mem is None:
        return None
    n, need = est
    here = need * ranks_share()
    if here <= mem:
        return None
    return (f"about {n:.2g} unknowns, ~{_human(here)} of memory on this host (at least "
            f"{BYTES_PER_UNKNOWN.get(int(dim), BYTES_PER_UNKNOWN[3]) / 1e3:g} kB per unknown); this machine has "
            f"{_human(mem)}: use fewer cells (or a larger cell_size), or spread the ranks over more hosts")
