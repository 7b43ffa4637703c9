# stppc: one command for the main job (make reproduce), one for the tests (make test).
# Both create .venv and install the project when it is missing.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export NUMBA_CACHE_DIR ?= $(CURDIR)/.numba_cache
export OMP_NUM_THREADS ?= 1
export OPENBLAS_NUM_THREADS ?= 1
export MKL_NUM_THREADS ?= 1

.PHONY: help install reproduce test test-slow test-full test-fast bench simulate compare ablate figures report notebook check golden robustness tradeoff frontier lint clean mutants

help:
	@echo "make reproduce  - every stage of the paper reproduction, then the report (NAME=, ARGS=, FORCE=1)"
	@echo "make test       - the test loop: every test but the slow sweeps (TEST_WORKERS=2, ARGS= for pytest)"
	@echo "make test-slow  - the slow sweeps (README walk, kills at every write point); CI runs both"
	@echo "make test-full  - make test and make test-slow in one run"
	@echo "make test-fast  - the unit tests but the slow sweeps (equations, metrics, claims; about half a minute)"
	@echo "make simulate   - the simulate stage into results/paper/simulate (ARGS= Hydra overrides)"
	@echo "make compare    - STPPC against the baseline and the benchmark designs into results/paper/compare"
	@echo "make ablate     - the standard ablation set as Hydra multiruns into results/paper/ablate"
	@echo "make robustness - the full robustness design into results/paper/robustness_full"
	@echo "make tradeoff   - STPPC's auxiliary-system rates b_l x b_u, the full grid -> results/paper/tradeoff_full"
	@echo "make frontier   - where each design works against the limit margin, the full study -> results/paper/frontier_full"
	@echo "make figures    - redraw the figures from the tables (never simulates)"
	@echo "make report     - rebuild the HTML report from the tables and figures"
	@echo "make notebook   - the report notebook as reports/build/report_notebook.ipynb, to open in Jupyter"
	@echo "make check      - the tolerance gate against tests/golden/ (ARGS= a changed scenario)"
	@echo "make golden     - rewrite the golden files (clean tree, paper scenario only)"
	@echo "make bench      - benchmarks -> results/bench.parquet (about 4 min)"
	@echo "make mutants    - the mutation harness -> results/mutants.parquet (ARGS=\"--only C01\")"
	@echo "make lint       - ruff and the import contracts of the layers"
	@echo "make install    - create .venv and install the project (every target does it when needed)"
	@echo "make clean      - remove generated output (outputs, multirun, results, reports/build)"

# uv installs what pip would (same resolver inputs: pyproject.toml), in about a quarter of
# pip's time on a fresh machine (65 s against 250 s measured); pip is the fallback
$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found (Python >= 3.11 needed)"; exit 1; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet uv
	$(VENV)/bin/uv pip install --quiet --python $(PY) --compile-bytecode -e '.[dev]' \
		|| $(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

install: $(STAMP)

# simulate, compare, ablate, robustness, tradeoff, frontier, figures, report in one process; unchanged stages are
# reused. Hydra overrides for the simulation stages: make reproduce ARGS="saturation.u_max=25";
# for one stage only: ARGS="compare:baseline.T_p=2.5 figures:dpi=300". NAME=umax25 keeps the
# run apart (results/umax25/, reports/build/umax25/); a result set built with other overrides
# is only replaced with FORCE=1.
reproduce: $(STAMP)
	$(PY) -m pipelines.reproduce $(if $(NAME),--name $(NAME)) $(if $(filter 1 yes true,$(FORCE)),--replace) $(ARGS)

# the test loop: every test but those marked slow, two workers (one per core), each test file
# on one worker; the compiled kernels are built once before the workers start (tests/conftest.py)
TEST_WORKERS ?= 2
XDIST := -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder
# the tests start many interpreters; with PYTHONDONTWRITEBYTECODE set each would compile the
# project's sources again (collection alone: 14 s against 6 s with bytecode)
test test-slow test-full test-fast: export PYTHONDONTWRITEBYTECODE =
test: $(STAMP)
	$(PY) -m pytest -q -m "not slow" $(XDIST) $(ARGS)

# the long sweeps marked slow (the README walk, a kill at every write point, the reader swap,
# the launchers' sweeps, the full report); .ci/run runs them after make test
test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow $(XDIST) $(ARGS)

# make test and make test-slow in one pytest run
test-full: $(STAMP)
	$(PY) -m pytest -q $(XDIST) $(ARGS)

# the edit loop: the equation, metric and claim tests (marker unit) but the exhaustive sweeps
# marked slow, on the same workers as make test (make mutants runs every unit test)
test-fast: $(STAMP)
	$(PY) -m pytest -q -m "unit and not slow" $(XDIST) $(ARGS)

bench: $(STAMP)
	$(PY) -m stppc.analysis.bench

# One stage into results/paper/ (or reports/build/); ARGS are Hydra overrides of that stage.
simulate: $(STAMP)
	$(PY) -m pipelines.simulate out_dir=results/paper/simulate $(ARGS)

compare: $(STAMP)
	$(PY) -m pipelines.compare out_dir=results/paper/compare $(ARGS)

# ablate: the standard ablation set (stppc.analysis.ablation.STANDARD_SET) as Hydra multiruns
ablate: $(STAMP)
	$(PY) -m pipelines.ablate out_dir=results/paper/ablate $(ARGS)

# tolerance gate against tests/golden/paper_metrics.json (ARGS: a changed scenario, shown as
# drift); only `make golden` rewrites the file, from a clean tree and the paper scenario
check: $(STAMP)
	$(PY) -m pipelines.check $(ARGS)

golden: $(STAMP)
	$(PY) -m pipelines.check gate.mode=golden $(ARGS)

# claims across plausible values of the unknowns (conf/robustness.yaml); reduced size for a
# quick look: make robustness ARGS="robustness.samples=64"
robustness: $(STAMP)
	$(PY) -m pipelines.robustness out_dir=results/paper/robustness_full $(ARGS)

# STPPC's own trade-off (conf/tradeoff.yaml): the auxiliary system's rates b_l x b_u of eq. (9)
# at the robustness design's points; the figures and the report show it instead of the reduced
# sweep of make reproduce
tradeoff: $(STAMP)
	$(PY) -m pipelines.tradeoff out_dir=results/paper/tradeoff_full $(ARGS)

# where each design works against the limit margin (conf/frontier.yaml): the full study
# (4096 points) into results/paper/frontier_full/, which the figures and the report then show;
# on a Dask cluster: make frontier ARGS="frontier.runner=dask frontier.scheduler=tcp://host:8786";
# an interrupted study resumes from its finished chunks
frontier: $(STAMP)
	$(PY) -m pipelines.frontier out_dir=results/paper/frontier_full $(ARGS)

figures: $(STAMP)
	$(PY) -m pipelines.figures $(ARGS)

report: $(STAMP)
	$(PY) -m pipelines.report $(ARGS)

# the report notebook (a jupytext script) as a classic .ipynb; open and rerun it in Jupyter
notebook: $(STAMP)
	mkdir -p reports/build
	$(VENV)/bin/jupytext --quiet --to notebook --output reports/build/report_notebook.ipynb reports/report_notebook.py

lint: $(STAMP)
	$(PY) -m ruff check stppc pipelines tests reports tools
	$(VENV)/bin/lint-imports

clean:
	rm -rf outputs multirun results reports/build .numba_cache

# mutation harness (not part of make test): seeded single bugs against the gate and the fast
# tests -> results/mutants.parquet; a subset: make mutants ARGS="--only C01,K03"
mutants: $(STAMP)
	$(PY) tools/mutants.py $(ARGS)
