# The README's two commands. Each does its own set-up: bootstrap creates .venv with
# Python 3.10 and the pinned stack when it is missing or out of date, else returns at once.
.PHONY: test test-fast demo venv clean

PY := .venv/bin/python

venv:
	@scripts/bootstrap.sh
	@scripts/install_render_libs.sh

# All tests, the slow end-to-end ones included (what CI runs).
test: venv
	@scripts/install_test_tools.sh
	$(PY) -m pytest $(PYTEST_ARGS)

# The fast tier (docs/testing.md): skips the slow end-to-end programs and the
# heavy tests that train or compile; every package's cheap checks remain.
test-fast: venv
	@scripts/install_test_tools.sh
	$(PY) -m pytest -m "not slow and not heavy" $(PYTEST_ARGS)

# The main job on its embedded default; see the README.
demo: venv
	.venv/bin/ohs-sweep $(DEMO_ARGS)

clean:
	rm -rf .venv .pytest_cache
