# Two commands do all the set-up on a fresh Debian machine: `make demo` and `make test`.
# Each creates .venv once, installs the package with its test extra once (re-installed only
# when pyproject.toml changes) and installs Debian's libosmesa6 (and, for the tests of the
# browser viewer, chromium) when they are missing.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
STAMP := $(VENV)/.installed
OUT ?= demo-out
DATA ?= demo-data
PYTEST_ARGS ?=

.PHONY: demo test bench clean osmesa chromium

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(VENV)/bin/python
	$(VENV)/bin/python -m pip install --quiet -e '.[test]'
	$(VENV)/bin/python -m pip install --quiet -e '.[viewer]' || \
	  echo "meshoptimizer could not be built (C++ compiler, python3-dev?): the viewer's scenes stay uncompressed" >&2
	$(VENV)/bin/mhvcsp warm
	touch $(STAMP)

osmesa:
	@if ! ldconfig -p | grep -q libOSMesa; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libosmesa6) >/dev/null; \
	  else \
	    echo "libOSMesa is missing; run: sudo apt-get install -y libosmesa6" >&2; exit 1; \
	  fi; \
	fi

chromium:
	@if ! command -v chromium >/dev/null; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium) >/dev/null; \
	  else \
	    echo "chromium is missing (browser tests will be skipped); run: sudo apt-get install -y chromium" >&2; \
	  fi; \
	fi

demo: $(STAMP) osmesa
	$(VENV)/bin/mhvcsp demo --out $(OUT) --data $(DATA)

test: $(STAMP) osmesa chromium
	$(VENV)/bin/python -m pytest -q $(PYTEST_ARGS)

bench: $(STAMP) osmesa
	$(VENV)/bin/mhvcsp bench

clean:
	rm -rf $(VENV) $(OUT) $(DATA) .pytest_cache
