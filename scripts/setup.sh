#!/usr/bin/env bash
# One-shot set-up of a cellmig development environment on Debian 12.
#   - installs Debian's MPI / BLAS / MUMPS / PT-Scotch / METIS / HDF5 when missing
#   - builds PETSc and petsc4py 3.26.1 from the PyPI sources against them, once per
#     configure line: the wheels are kept in .wheels/<hash of the options>/ (git-ignored),
#     because pip's own wheel cache does not key on PETSC_CONFIGURE_OPTIONS
#   - creates .venv with cellmig (editable), its plugin packages (plugins/*) and the test tools
# A second run on the same machine reuses everything and takes well under a minute.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
PETSC_VERSION=3.26.1

log() { printf '[setup] %s\n' "$*"; }

# --- Debian packages ---------------------------------------------------------------
DEB_PKGS="libopenmpi-dev openmpi-bin libopenblas-dev liblapack-dev gfortran libmumps-dev \
libscalapack-openmpi-dev libptscotch-dev libmetis-dev libhdf5-openmpi-dev pkg-config make patchelf"
missing=""
for p in $DEB_PKGS; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
  log "installing Debian packages:$missing"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $missing
fi

# --- PETSc / petsc4py wheels, cached by configure line -----------------------------
export PETSC_CONFIGURE_OPTIONS="--with-cuda=0 --with-x=0 --with-fortran-bindings=0 --with-debugging=0 \
--with-mumps-include=/usr/include --with-mumps-lib=[-ldmumps,-lmumps_common,-lpord] \
--with-scalapack-lib=-lscalapack-openmpi \
--with-ptscotch-include=/usr/include/scotch --with-ptscotch-lib=[-lptscotch,-lptscotcherr,-lscotch,-lscotcherr] \
--with-hdf5-include=/usr/include/hdf5/openmpi --with-hdf5-lib=[-L/usr/lib/x86_64-linux-gnu/hdf5/openmpi,-lhdf5] \
--with-metis-include=/usr/include --with-metis-lib=-lmetis"
HASH=$(printf '%s|%s|%s' "$PETSC_VERSION" "$PETSC_CONFIGURE_OPTIONS" "$(python3 -c 'import sys;print(sys.version_info[:2])')" | sha256sum | cut -c1-16)
WHEELS="$ROOT/.wheels/$HASH"
# A second, machine-wide copy lets a fresh clone on the same machine (CI) skip the build.
SHARED="${CELLMIG_WHEEL_CACHE:-$HOME/.cache/cellmig/wheels}/$HASH"
mkdir -p "$WHEELS"
if ! ls "$WHEELS"/petsc4py-*.whl >/dev/null 2>&1 && ls "$SHARED"/petsc4py-*.whl >/dev/null 2>&1; then
  log "reusing PETSc wheels from $SHARED"
  cp "$SHARED"/*.whl "$WHEELS"/
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  log "creating .venv"
  "$PY" -m venv .venv
fi
VPIP=".venv/bin/python -m pip"
$VPIP install -q --upgrade pip setuptools wheel >/dev/null
$VPIP install -q "numpy>=1.26" "cython>=3" >/dev/null

if ! ls "$WHEELS"/petsc-"$PETSC_VERSION"-*.whl >/dev/null 2>&1; then
  log "building PETSc $PETSC_VERSION (10-16 minutes on 2 cores; cached afterwards in $WHEELS)"
  $VPIP wheel --no-deps --no-build-isolation -w "$WHEELS" "petsc==$PETSC_VERSION"
fi
$VPIP install -q --no-deps "$WHEELS"/petsc-"$PETSC_VERSION"-*.whl
if ! ls "$WHEELS"/petsc4py-"$PETSC_VERSION"-*.whl >/dev/null 2>&1; then
  log "building petsc4py $PETSC_VERSION"
  $VPIP wheel --no-deps --no-build-isolation -w "$WHEELS" "petsc4py==$PETSC_VERSION"
fi
$VPIP install -q --no-deps "$WHEELS"/petsc4py-"$PETSC_VERSION"-*.whl
mkdir -p "$SHARED" && cp -n "$WHEELS"/*.whl "$SHARED"/ 2>/dev/null || true

# --- cellmig and the rest ----------------------------------------------------------
log "installing cellmig and its dependencies"
$VPIP install -q -e ".[test]"
for plugin in plugins/*/; do      # every plugin package of the project (cellmig-lab, cellmig-shapes, ...)
  if [ -f "$plugin/pyproject.toml" ]; then
    $VPIP install -q -e "$plugin"
  fi
done
# bytecode written now, as pip does for a regular install: an editable install otherwise
# compiles every module at each start where bytecode is not written (PYTHONDONTWRITEBYTECODE),
# 0.15 s of a short run's whole process (measured)
.venv/bin/python -m compileall -q cellmig plugins >/dev/null || true
.venv/bin/python -c "from petsc4py import PETSc; import mpi4py, cellmig; print('[setup] ok: PETSc', '.'.join(map(str, PETSc.Sys.getVersion())), 'cellmig', cellmig.__version__)"
