VENV   ?= .venv
PY     := $(VENV)/bin/python
SETUP  := .ci/setup-env
OUT    ?= build

.PHONY: setup demo test bench clean

setup:
	@VENV=$(VENV) $(SETUP)

demo: setup
	@mkdir -p $(OUT)
	$(VENV)/bin/dvr-mi render scenes/demo.xml -o $(OUT)/demo.png
	@echo "demo image: $(OUT)/demo.png"

test: setup
	$(PY) -m pytest -q tests

bench: setup
	$(PY) validation/bench_throughput.py --json $(OUT)/bench.json

clean:
	rm -rf $(OUT) .pytest_cache
