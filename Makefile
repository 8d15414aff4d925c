# The two commands of the README: `make run` and `make test`. Both build .venv first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: run test venv clean browser cyclictest bench fault-table

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/abs-hil run

test: $(STAMP) browser cyclictest
	$(BIN)/python -m pytest

# The machine's own timing floor for `abs-hil bench` (Debian rt-tests); installed when root.
cyclictest:
	@command -v cyclictest >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq rt-tests >/dev/null) || \
	  echo "cyclictest not installed: abs-hil bench reports no floor"; }

bench: $(STAMP) cyclictest
	$(BIN)/abs-hil bench --runs 30

# docs/fault-matrix.md from the figures of the last `make test` (test-output/fault_matrix.json).
fault-table: $(STAMP)
	$(BIN)/python tests/fault_table.py

# The dashboard's browser test needs Debian's Chromium; installed here when we are root
# (as in CI). Elsewhere the test skips and says why.
browser:
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) || \
	  echo "chromium not installed: the dashboard browser test will skip"; }

clean:
	rm -rf $(VENV) runs build *.egg-info

.PHONY: bench-codec c-code
bench-codec: $(STAMP)
	$(BIN)/python -m firmware_protocol.bench

c-code: $(STAMP)
	$(BIN)/python -m firmware_protocol.generate_c
