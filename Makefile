# rx90 — two commands a new user needs:
#   make demo   set up .venv and run the whole pipeline on the virtual RX90B (artefacts/ and figures)
#   make test   set up .venv and run the test suite
# `make all` runs the pipeline make-style: each stage is skipped when its outputs are recorded
# against the same input and config hashes (rx90 checks the hashes; make checks timestamps).

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
RX90 := $(VENV)/bin/rx90
STAMP := $(VENV)/.rx90-installed
OUT := artefacts
ROBOT := configs/robots/rx90b.yaml

.PHONY: demo test all venv bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[test]'
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest

demo: $(STAMP)
	$(MAKE) --no-print-directory all
	@echo "demo: artefacts and figures in $(OUT)/"

SEAMS := line corner_follow corner_fixed

all: $(OUT)/configs/rx90b.config-check.json $(OUT)/configs/puma560.config-check.json \
     $(OUT)/excite/trajectory.parquet \
     $(foreach s,$(SEAMS),$(OUT)/simulate/$(s).summary.json)

$(OUT)/configs/%.config-check.json: configs/robots/%.yaml $(STAMP)
	$(RX90) config check $< --out $(OUT)/configs

# excitation trajectory (thesis 4.4.1): about 2 minutes
$(OUT)/excite/trajectory.parquet: $(ROBOT) $(STAMP)
	$(RX90) excite --robot $(ROBOT) --out $(OUT)/excite

# seams of thesis 5.5 on the model (config priors until identification is in the demo)
$(OUT)/simulate/%.summary.json: configs/seams/%.yaml $(ROBOT) $(STAMP)
	$(RX90) simulate --seam $< --robot $(ROBOT) --out $(OUT)/simulate

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b; done

clean:
	rm -rf $(OUT)
