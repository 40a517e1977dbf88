# Set-up and entry points. Every target creates (or reuses) .venv and installs the project into it.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: demo test bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,bench,smart]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/hil link pssch --mcs 21 --transmission-format 1 --payload-bytes 300 --snr-db 8:13:0.5 --max-frames 300 --out out/demo
	$(VENV)/bin/hil run scenarios/hil3.toml --out out/demo/hil3-predictive
	$(VENV)/bin/hil run scenarios/hil3.toml --set app.mode=baseline --out out/demo/hil3-baseline
	$(VENV)/bin/hil compare out/demo/hil3-predictive out/demo/hil3-baseline
	$(VENV)/bin/hil run scenarios/highway_density.toml --set run.duration_ms=1000 --out out/demo/highway-density
	@echo "plots: out/demo/pssch.png out/demo/hil3-*/status.png out/demo/hil3-*/trajectory.png out/demo/highway-density/*.png"

test: $(STAMP)
	$(PY) -m pytest

bench: $(STAMP)
	@for f in benchmarks/bench_*.py; do echo "== $$f"; $(PY) $$f || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache
