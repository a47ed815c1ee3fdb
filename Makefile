VENV   ?= .venv
PY     := $(VENV)/bin/python
SETUP  := .ci/setup-env
OUT    ?= build
# pytest-xdist workers: three keep two cores busy while one traces Python or waits on a process
JOBS   ?= 3

.PHONY: setup demo test bench validate clean

setup:
	@VENV=$(VENV) $(SETUP)

demo: setup
	@mkdir -p $(OUT)
	$(VENV)/bin/dvr-mi render scenes/demo.xml -o $(OUT)/demo.png
	@echo "demo image: $(OUT)/demo.png"

test: setup
	$(PY) -m pytest -q -n $(JOBS) --dist loadgroup tests

validate: setup
	$(VENV)/bin/dvr-mi validate --quick --out docs/results/quick

bench:
	@VENV=$(VENV) EXTRAS=test,bench $(SETUP)
	$(PY) -m dvr_mi.validation.bench --out $(OUT)

clean:
	rm -rf $(OUT) .pytest_cache
