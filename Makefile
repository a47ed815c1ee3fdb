VENV   ?= .venv
PY     := $(VENV)/bin/python
SETUP  := .ci/setup-env
OUT    ?= build

.PHONY: setup demo test bench validate clean

setup:
	@VENV=$(VENV) $(SETUP)

demo: setup
	@mkdir -p $(OUT)
	$(VENV)/bin/dvr-mi render scenes/demo.xml -o $(OUT)/demo.png
	@echo "demo image: $(OUT)/demo.png"

test: setup
	$(PY) -m pytest -q tests

validate: setup
	$(VENV)/bin/dvr-mi validate --quick --out validation/results/quick

bench:
	@VENV=$(VENV) EXTRAS=test,bench $(SETUP)
	$(PY) validation/bench_throughput.py --json $(OUT)/bench.json
	$(PY) validation/bench_lookups.py --json $(OUT)/lookups.json
	$(PY) validation/bench_scaling.py --json $(OUT)/scaling.json
	$(PY) validation/bench_gradients.py --json $(OUT)/gradients.json
	$(PY) validation/bench_interactive.py --json $(OUT)/interactive.json
	$(PY) validation/bench_bricks.py --json $(OUT)/bricks.json
	$(PY) validation/compare_vtk.py --out $(OUT)

clean:
	rm -rf $(OUT) .pytest_cache
