"""Meshes from gmsh: a geometry built with the gmsh Python API, a .geo script or a .msh file.

Rank 0 runs gmsh and extracts the cell list, the vertex coordinates and the physical
groups (facet groups become boundary regions, cell groups cell regions, by their
physical names); `mesh.from_cell_list` then builds and distributes the DMPlex.

A .geo file is a program of gmsh's language, and a config (or a run folder) may come from
someone else: `SystemCall "..."` runs a shell command, `Include`/`Merge` read other files,
`Save`/`Print`/`Printf(...) > "f"` write them. gmsh has no option that turns these off (its
SystemCall calls system() directly), so `geo_refusals` reads the script first (comments and
strings taken out as gmsh's own lexer does) and a .geo that does more than plain geometry is
refused. The file is then opened from a private copy in a fresh folder: gmsh also merges a
`FILE.opt` beside any file it opens (a .msh too), and resolves relative names from there.
"""
from __future__ import annotations

import os
import re
import shutil
import tempfile
from typing import Callable

import numpy as np

from .mesh import Mesh, from_cell_list

# gmsh element types: (dimension, number of corner nodes) for the simplices we accept
_SIMPLEX = {1: (1, 2), 8: (1, 2), 2: (2, 3), 9: (2, 3), 4: (3, 4), 11: (3, 4)}


class MeshError(ValueError):
    pass


def _extract(gmsh, dim: int):
    tags, xyz, _ = gmsh.model.mesh.getNodes()
    coords_all = np.asarray(xyz).reshape(-1, 3)[:, :dim]
    index = {int(t): i for i, t in enumerate(tags)}
    etypes, _, enodes = gmsh.model.mesh.getElements(dim)
    cells = []
    for et, nodes in zip(etypes, enodes):
        if et not in _SIMPLEX or _SIMPLEX[et][0] != dim:
            name = gmsh.model.mesh.getElementProperties(et)[0]
            raise MeshError(f"unsupported cell type {name!r} in a {dim}D mesh (triangles and tetrahedra are)")
        nn = gmsh.model.mesh.getElementProperties(et)[3]
        k = _SIMPLEX[et][1]
        cells.append(np.asarray(nodes, dtype=np.int64).reshape(-1, nn)[:, :k])
    if not cells:
        raise MeshError(f"the mesh has no {dim}D cells")
    cells = np.vstack(cells)
    cells = np.vectorize(index.__getitem__)(cells)
    used, inv = np.unique(cells, return_inverse=True)
    cells = inv.reshape(cells.shape)
    coords = coords_all[used]
    renum = {int(tags[u]): i for i, u in enumerate(used)}
    facet_regions, cell_regions = {}, {}
    for gdim, gtag in gmsh.model.getPhysicalGroups():
        name = gmsh.model.getPhysicalName(gdim, gtag) or f"{gdim}d_{gtag}"
        if gdim == dim - 1:
            sel = set()
            for ent in gmsh.model.getEntitiesForPhysicalGroup(gdim, gtag):
                ets, _, ens = gmsh.model.mesh.getElements(gdim, ent)
                for et, nodes in zip(ets, ens):
                    nn = gmsh.model.mesh.getElementProperties(et)[3]
                    k = dim  # corner nodes of a facet
                    arr = np.asarray(nodes, dtype=np.int64).reshape(-1, nn)[:, :k]
                    for row in arr:
                        ids = [renum.get(int(t)) for t in row]
                        if None not in ids:       # a facet of no cell (a stray line) is ignored
                            sel.add(tuple(sorted(ids)))
            facet_regions[name] = sel
        elif gdim == dim:
            cell_regions[name] = None  # filled below
    if cell_regions:
        for gdim, gtag in gmsh.model.getPhysicalGroups(dim):
            name = gmsh.model.getPhysicalName(gdim, gtag) or f"{gdim}d_{gtag}"
            ids = []
            for ent in gmsh.model.getEntitiesForPhysicalGroup(gdim, gtag):
                _, etags, _ = gmsh.model.mesh.getElements(gdim, ent)
                ids.extend(int(t) for arr in etags for t in arr)
            cell_regions[name] = ids
        # element tags -> row numbers
        all_tags = np.concatenate([np.asarray(t) for t in gmsh.model.mesh.getElements(dim)[1]])
        row = {int(t): i for i, t in enumerate(all_tags)}
        cell_regions = {k: np.array([row[t] for t in v], dtype=np.int64) for k, v in cell_regions.items()}
    _check_volumes(cells, coords, dim)
    return cells, coords, facet_regions, cell_regions


def _check_volumes(cells, coords, dim):
    X = coords[cells]
    J = np.transpose(X[:, 1:] - X[:, :1], (0, 2, 1))
    vol = np.abs(np.linalg.det(J)) if dim > 1 else np.abs(J[:, 0, 0])
    scale = (np.ptp(coords, axis=0).max() / max(len(cells), 1) ** (1 / dim)) ** dim
    bad = np.flatnonzero(vol <= 1e-12 * scale)
    if len(bad):
        raise MeshError(f"{len(bad)} cell(s) of zero volume (the first is cell {bad[0]})")


# -- what a .geo file may do -----------------------------------------------------------------

# words of gmsh's language (src/parser/Gmsh.l and Gmsh.y) that reach beyond the geometry
_GEO_FORBIDDEN = {
    **dict.fromkeys(("SystemCall", "System", "NonBlockingSystemCall", "Shell", "ExternalProcess", "CommandLine"),
                    "runs a program"),
    **dict.fromkeys(("OnelabRun", "SendToServer"), "talks to another program"),
    **dict.fromkeys(("Include", "Merge", "MergeWithBoundingBox", "ShapeFromFile", "ListFromFile", "FileExists",
                     "FileName"), "reads another file"),
    **dict.fromkeys(("Save", "Print", "CreateDir", "DeleteFile", "RenameFile", "RemoveFile"), "writes files"),
    "Sleep": "pauses the process", "Exit": "ends the process", "Plugin": "runs a gmsh plugin",
    # the environment is the process's: programs started later (solvers, compilers) inherit it
    "SetEnv": "changes the process environment", "GetEnv": "reads the process environment",
    **dict.fromkeys(("GetValue", "GetStringValue"), "asks for input on the terminal"),
    "S2N": "makes a name from a string (it could name any command)",
    "StringToName": "makes a name from a string (it could name any command)",
}
# option categories a plain geometry has no use for (programs, files, exit-on-error behaviour);
# Mesh.* and Geometry.* options stay allowed, and these few General ones
_GEO_OPTION_CATEGORIES = ("General", "Solver", "PostProcessing", "Fltk")
_GEO_GENERAL_OK = {"Terminal", "Verbosity", "NumThreads", "ExpertMode"}
GEO_MAX_BYTES = 10 * 2**20
_NUMBER = re.compile(r"\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?")
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def geo_tokens(text: str):
    """(line, kind, text) of a .geo script as gmsh's lexer cuts it: `//` and `/* */` comments
    dropped, "..." and '...' strings one token each (no escapes, as in gmsh), names, numbers,
    other characters one by one (`>>` as one)."""
    i, line, n = 0, 1, len(text)
    while i < n:
        c = text[i]
        if c == "\n":
            line, i = line + 1, i + 1
        elif c.isspace():
            i += 1
        elif text.startswith("//", i):
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif text.startswith("/*", i):
            j = text.find("*/", i + 2)
            j = n if j < 0 else j + 2
            line += text.count("\n", i, j)
            i = j
        elif c in "\"'":
            j = text.find(c, i + 1)
            j = n if j < 0 else j + 1
            yield line, "str", text[i:j]
            line += text.count("\n", i, j)
            i = j
        elif (m := _NAME.match(text, i)) or (m := _NUMBER.match(text, i)):
            yield line, "name" if m.re is _NAME else "number", m.group()
            i = m.end()
        else:
            op = ">>" if text.startswith(">>", i) else c
            yield line, "op", op
            i += len(op)


def geo_refusals(path: str, limit: int = 5) -> list[tuple[int, str]]:
    """(line, why) for each thing in a .geo script that is more than plain geometry (at most
    `limit`); [] for a plain one. A file that cannot be read is one refusal at line 0."""
    try:
        if not os.path.isfile(path):
            return [(0, "is not a regular file")]
        if os.path.getsize(path) > GEO_MAX_BYTES:
            return [(0, f"is larger than {GEO_MAX_BYTES // 2**20} MB, more than a geometry script")]
        with open(path, encoding="utf-8", errors="replace") as fh:
            text = fh.read(GEO_MAX_BYTES + 1)
    except OSError as exc:
        return [(0, f"cannot be read: {exc.strerror or exc}")]
    toks = list(geo_tokens(text))
    out = []
    for k, (line, kind, word) in enumerate(toks):
        if kind != "name":
            continue
        nxt = toks[k + 1][2] if k + 1 < len(toks) else ""
        why = _GEO_FORBIDDEN.get(word)
        if why is None and word in ("Printf", "Sprintf") and _redirected(toks, k + 1):
            why = "writes to a file (> or >>)"
        label = word
        if why is None and word in _GEO_OPTION_CATEGORIES and nxt in (".", "["):
            opt = toks[k + 2][2] if k + 2 < len(toks) else ""
            if not (word == "General" and opt in _GEO_GENERAL_OK):
                label, why = f"{word}.{opt}", f"is a {word} option (they name programs and files, or end the process)"
        if why is not None:
            out.append((line, f"{label} {why}"))
            if len(out) >= limit:
                break
    return out


def _redirected(toks, k) -> bool:
    """Whether the parenthesised arguments starting at toks[k] are followed by > or >>."""
    if k >= len(toks) or toks[k][2] != "(":
        return False
    depth = 0
    for j in range(k, len(toks)):
        if toks[j][2] == "(":
            depth += 1
        elif toks[j][2] == ")":
            depth -= 1
            if depth == 0:
                return j + 1 < len(toks) and toks[j + 1][2] in (">", ">>")
    return False


GEO_ADVICE = "a .geo is read only if it is plain geometry (or give a .msh)"


def source_refusals(path: str) -> list[str]:
    """Why cellmig will not hand the file `path` to gmsh: 'FILE:LINE: what' for each command of
    a .geo that is more than geometry, or a kind of file other than .geo and .msh (gmsh reads
    a file of any other name as a script). [] when it may."""
    ext = os.path.splitext(str(path))[1].lower()
    if ext == ".msh":
        return []
    if ext != ".geo":
        return [f"{path}: a gmsh domain reads a .geo (plain geometry) or a .msh file, not {ext or 'a file without extension'}"]
    return [f"{path}:{line}: {why}; {GEO_ADVICE}" if line else f"{path}: {why}"
            for line, why in geo_refusals(path)]


def load(comm, source: str | Callable, dim: int, size: float | None = None, partitioner: str | None = None) -> Mesh:
    """source: a path to .geo/.msh, or a callable(gmsh) that builds geometry and physical groups."""
    rank = comm.Get_rank() if hasattr(comm, "Get_rank") else comm.getRank()
    payload, error = None, None
    if rank == 0:
        try:
            payload = _run_gmsh(source, dim, size)
        except Exception as exc:  # report on every rank, never hang the others
            error = f"{type(exc).__name__}: {exc}" if not isinstance(exc, (MeshError, FileNotFoundError)) else str(exc)
    mpicomm = comm.tompi4py() if hasattr(comm, "tompi4py") else comm
    error = mpicomm.bcast(error, root=0)
    if error:
        raise MeshError(error)
    regions = mpicomm.bcast(sorted(payload[2]) + ["\0"] + sorted(payload[3]) if rank == 0 else None, root=0)
    sep = regions.index("\0")
    fnames, cnames = regions[:sep], regions[sep + 1:]
    if rank == 0:
        cells, coords, fregs, cregs = payload
    else:
        cells = coords = None
        fregs = {n: set() for n in fnames}
        cregs = {n: np.zeros(0, np.int64) for n in cnames}
    return from_cell_list(comm, dim, cells, coords, fregs, cregs, partitioner=partitioner)


def _run_gmsh(source, dim, size):
    import gmsh
    started = False
    if not gmsh.isInitialized():
        gmsh.initialize(interruptible=False)
        started = True
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.clear()
        if callable(source):
            source(gmsh)
            if size:
                gmsh.option.setNumber("Mesh.MeshSizeMax", size)
            gmsh.model.mesh.generate(dim)
        else:
            path = str(source)
            if not os.path.exists(path):
                raise FileNotFoundError(f"mesh file {path!r} does not exist")
            refused = source_refusals(path)
            if refused:
                raise MeshError(refused[0])
            _open_private_copy(gmsh, path)
            if path.lower().endswith(".geo"):
                if size:
                    gmsh.option.setNumber("Mesh.MeshSizeMax", size)
                gmsh.model.mesh.generate(dim)
        return _extract(gmsh, dim)
    finally:
        gmsh.clear()
        if started:
            gmsh.finalize()


def _open_private_copy(gmsh, path: str) -> None:
    """gmsh.open on a copy of `path` alone in a fresh folder (no FILE.opt beside it, no
    relative name reaching the original's neighbours), named by its kind (.geo or .msh)."""
    tmp = tempfile.mkdtemp(prefix="cellmig-gmsh-")
    try:
        copy = os.path.join(tmp, "mesh" + os.path.splitext(path)[1].lower())
        shutil.copyfile(path, copy)
        try:
            gmsh.open(copy)
        except Exception as exc:
            raise MeshError(f"gmsh cannot read {path!r}: {str(exc).replace(copy, path)}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# -- shapes for 2D scenes ------------------------------------------------------------------

def disc(radius: float, centre=(0.0, 0.0)):
    """A disc; boundary region `edge`, cell region `monolayer`."""
    def build(gmsh):
        gmsh.model.add("disc")
        s = gmsh.model.occ.addDisk(centre[0], centre[1], 0.0, radius, radius)
        gmsh.model.occ.synchronize()
        curves = [c[1] for c in gmsh.model.getBoundary([(2, s)], oriented=False)]
        gmsh.model.setPhysicalName(1, gmsh.model.addPhysicalGroup(1, curves), "edge")
        gmsh.model.setPhysicalName(2, gmsh.model.addPhysicalGroup(2, [s]), "monolayer")
    return build


def rounded_rectangle(length: float, width: float, radius: float, centre=(0.0, 0.0)):
    """A rectangle with rounded corners; boundary region `edge`, cell region `monolayer`."""
    def build(gmsh):
        gmsh.model.add("rounded_rectangle")
        s = gmsh.model.occ.addRectangle(centre[0] - length / 2, centre[1] - width / 2, 0.0, length, width,
                                        roundedRadius=radius)
        gmsh.model.occ.synchronize()
        curves = [c[1] for c in gmsh.model.getBoundary([(2, s)], oriented=False)]
        gmsh.model.setPhysicalName(1, gmsh.model.addPhysicalGroup(1, curves), "edge")
        gmsh.model.setPhysicalName(2, gmsh.model.addPhysicalGroup(2, [s]), "monolayer")
    return build
