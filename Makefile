VENV   ?= .venv
PY     := $(VENV)/bin/python
SETUP  := .ci/setup-env
OUT    ?= build
# pytest-xdist workers: three keep two cores busy while one traces Python or waits on a process
JOBS   ?= 3

.PHONY: setup demo test check bench validate clean

setup:
	@VENV=$(VENV) $(SETUP)

demo: setup
	@mkdir -p $(OUT)
	$(VENV)/bin/dvr-mi render scenes/demo.xml -o $(OUT)/demo.png
	@echo "demo image: $(OUT)/demo.png"

test: setup
	$(PY) -m pytest -q -n $(JOBS) --dist loadgroup tests

# the inner loop: the suite less its slowest files (the browser, every shipped scene in every
# mode, the README's commands, the validator's studies, Dask clusters, Ctrl-C), under 2 minutes
# on 2 cores; it imports every module of dvr_mi (tests/test_layout.py)
CHECK_SKIPS := test_readme test_shipped_scenes test_validation_studies test_viewer test_viewer_bricks test_bricked \
               test_interrupts test_cli_volumes test_distributed
check: setup
	$(PY) -m pytest -q -n $(JOBS) --dist loadgroup $(addprefix --ignore=tests/,$(addsuffix .py,$(CHECK_SKIPS))) tests

validate: setup
	$(VENV)/bin/dvr-mi validate --quick --out docs/results/quick

bench:
	@VENV=$(VENV) EXTRAS=test,bench $(SETUP)
	$(PY) -m dvr_mi.validation.bench --out $(OUT)

clean:
	rm -rf $(OUT) .pytest_cache
