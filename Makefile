# The README's two commands: `make demo` and `make test`. Both create .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# CI adds the optional extras (`make test EXTRAS=dev,postgres,deep,embed,gym,fronts,pql`):
# PyTorch is large, so a laptop's `make test` skips the DQN and MiniLM tests unless it asks for
# them. The extra pql also installs morl-baselines itself, without its requirements.
EXTRAS ?= dev,postgres
comma := ,
STAMP := $(VENV)/.installed-$(shell cksum pyproject.toml | cut -d' ' -f1)-$(subst $(comma),-,$(EXTRAS))

.PHONY: demo test test-all test-boundscheck lint bench bench-quick serve clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[$(EXTRAS)]"
	$(if $(filter pql,$(subst $(comma), ,$(EXTRAS))),$(BIN)/pip install --quiet --no-deps "morl-baselines==1.3.0")
	rm -f $(VENV)/.installed-*
	touch $@

demo: $(STAMP)
	$(BIN)/qstore demo

lint: $(STAMP)
	$(BIN)/ruff check app qstore_lab tests migrations
	$(BIN)/mypy app qstore_lab

# two workers: most tests wait on a live server or a database, so two halve the wall time on
# a 2-core machine (404 s → 197 s); the slow suite runs alone, serially (its timing matters)
test: lint
	$(BIN)/pytest -q -n 2

# the reliability suite too (kill -9, concurrent workers, scale-out, Schemathesis, the first
# start on a fresh kernel cache): what CI runs — the rest on two workers as `test` does, then
# the slow tests by themselves
test-all: lint
	$(BIN)/pytest -q -n 2 -m "not slow" --durations=25
	QSTORE_TEST_SLOW=1 $(BIN)/pytest -q -m slow --durations=0

# the kernels' tests with numba's bounds checks compiled in, into a cache of their own (the
# default cache would hand back kernels compiled without them): an index out of bounds is then
# an IndexError (a failed test, a 500), not silent memory corruption. CI runs it after test-all.
# (tests/service/api/test_kernel_shapes.py drives the stochastic solvers through the API: the rest of
# the API tests run unchecked, in test-all, to keep this run within about five minutes)
BOUNDSCHECK_TESTS := tests/solvers tests/core/test_graph.py tests/core/test_graph_build.py \
	tests/core/test_graph_stochastic.py tests/service/api/test_compose.py \
	tests/service/api/test_fronts_api.py tests/service/api/test_kernel_shapes.py \
	tests/service/api/test_boundscheck_server.py tests/service/api/test_front_caps.py
test-boundscheck: $(STAMP)
	@cache="$$(mktemp -d)"; \
	echo "test-boundscheck: NUMBA_BOUNDSCHECK=1 NUMBA_CACHE_DIR=$$cache pytest -q -n 2 $(BOUNDSCHECK_TESTS)"; \
	NUMBA_BOUNDSCHECK=1 NUMBA_CACHE_DIR="$$cache" $(BIN)/pytest -q -n 2 $(BOUNDSCHECK_TESTS); \
	status=$$?; rm -rf "$$cache"; exit $$status

bench: $(STAMP)
	$(BIN)/qstore bench all --out bench/results

bench-quick: $(STAMP)
	$(BIN)/qstore bench all --quick --out /tmp/qstore-bench

serve: $(STAMP)
	$(BIN)/qstore serve

clean:
	rm -rf $(VENV) demo-out qstore.db qstore.db-wal qstore.db-shm qstore.db.migrate-lock
