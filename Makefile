# cellmig: the two commands of the README.
#   make demo   set up (once), then run the default scene into runs/demo; --force: runs/demo is the demo's own folder, each demo replaces the last
#   make test   set up (once), then the test suite: serially, then its MPI cases on 2 ranks
VENV      := .venv
PY        := $(VENV)/bin/python
MPIEXEC   := OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1 mpiexec
PYTEST    := $(PY) -m pytest -p no:cacheprovider

.PHONY: setup demo test test-serial test-mpi test-bench bench bench-quick clean

setup:
	bash scripts/setup.sh

demo: setup
	$(VENV)/bin/cellmig run -o runs/demo --force

test: setup
	$(MAKE) test-serial test-mpi

# two pytest-xdist workers for the serial tests (each test owns its tmp_path; a command on several
# ranks has the machine to itself: tests/conftest.py, whole_machine); then, by itself, the test that
# uninstalls a plugin package for a while
test-serial:
	$(PYTEST) -q -n 2 --dist worksteal -m "not alone and not bench" tests plugins/cellmig-lab/tests plugins/cellmig-axisym/tests
	$(PYTEST) -q -m alone tests/test_plugins.py

test-mpi:
	$(MPIEXEC) -n 2 $(PY) -m mpi4py -m pytest -p no:cacheprovider --color=no -q -m mpi tests

# the benchmarks' quick modes, checked against answers they do not compute (CI runs them after make test)
test-bench: setup
	$(PYTEST) -q -m bench tests/test_benchmarks.py

# the benchmark suite (benchmarks/README.md): every member, docs/accuracy-vs-speed.md made whole
bench: setup
	$(PY) benchmarks/run.py

bench-quick: setup
	$(PY) benchmarks/run.py --quick --out runs/bench-quick --doc runs/bench-quick/accuracy-vs-speed.md

clean:
	rm -rf runs .pytest_cache
