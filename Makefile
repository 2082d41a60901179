# The two newcomer commands (see README): `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: setup demo test bench clean report-check chromium

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

setup: $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@# pip hides the build's own words: name any compiled core that was not built
	@$(BIN)/python -m agent.accel >/dev/null 2>&1 || $(BIN)/python -m agent.accel || true

demo: setup
	$(BIN)/python -m tools.demo

# The identifier's tests, run a second time on the Python/numpy references alone
# (LOADER_PUREPYTHON=1), so both paths of every stage are tested.
IDENT_TESTS := tests/test_events.py tests/test_cycles.py tests/test_estimates.py \
	tests/test_lowpass.py tests/test_streaming.py tests/test_disturbances.py \
	tests/test_rule_pins.py tests/test_families.py tests/test_oracle.py tests/test_accel.py \
	tests/test_matcher_compiled.py tests/test_fuzz.py tests/test_stage_checks.py

test: setup
	$(BIN)/ruff check agent collector shared tests tools
	$(BIN)/mypy agent collector shared tools
	$(BIN)/python -m pytest -q
	LOADER_PUREPYTHON=1 $(BIN)/python -m pytest -q $(IDENT_TESTS)

bench: setup
	$(BIN)/loader-agent bench

# The usage report as a customer sees it, in headless Chromium: builds a small fleet,
# writes report-check/report.html, fails if the text shown names a view or column or a
# chart's label leaves its chart, overlaps another or is under 11 px at 1280 px, and
# writes a screenshot per section to report-check/screens/ to look at (a one-day fleet's
# too).
report-check: setup chromium
	$(BIN)/python -m tests.report_browser --out report-check

# Debian's chromium package, when no Chromium is on PATH (needs root; tests that render
# the report skip, saying so, without it).
chromium:
	@command -v chromium >/dev/null || command -v chromium-browser >/dev/null || \
	  { DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium || \
	    { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium; }; }

# Everything built or cached: the venv, setuptools' build/ and egg-info, the compiled cores
# built in place beside their sources (agent/accel says which), byte code and tool caches.
clean:
	rm -rf $(VENV) build dist *.egg-info demo report-check \
	  .pytest_cache .hypothesis .mypy_cache .ruff_cache
	find agent \( -name '_fast*.so' -o -name '_fast*.pyd' \) -delete
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
