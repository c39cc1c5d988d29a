# Two commands do everything on a fresh machine: `make demo` and `make test`.
# Each creates .venv if it is missing and installs the package into it (editable, with tests).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
# Headless and CPU-only, so the same commands work on a laptop, a server and CI. On a GPU
# machine (pip install -e ".[cuda]"), `make lab JAX_PLATFORMS=` or `make demo JAX_PLATFORMS=`
# lets JAX pick the GPU; make test always runs on the CPU.
JAX_PLATFORMS ?= cpu
RUN    := MPLBACKEND=Agg JAX_PLATFORMS=$(JAX_PLATFORMS)

.PHONY: install demo test lab bench figures clean workspace grade handout autograder site

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[test,site]"
	touch $(STAMP)

demo: $(STAMP)
	$(RUN) $(PY) -m minicrl demo --out runs/demo

# Most of the suite's time is XLA compiling small programs, on one thread. So: two pytest-xdist
# workers; XLA's optimisation passes off and its faster-compiling elemental emitters on (the
# grader's settings, tests/grading/gradelib.py CHILD_ENV: the values are the same to float
# rounding); and one compilation cache per run, shared by workers, notebook kernels and grader
# children, since many tests build the same training loop. Benchmarks and notebooks opened by
# hand run fully optimised.
TEST_WORKERS ?= 2
TEST_XLA     := JAX_DISABLE_MOST_OPTIMIZATIONS=1 XLA_FLAGS=--xla_cpu_use_fusion_emitters=false \
                JAX_COMPILATION_CACHE_DIR=$(CURDIR)/.pytest_cache/xla JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0.2

test: $(STAMP)
	rm -rf .pytest_cache/xla .pytest_cache/site
	MPLBACKEND=Agg JAX_PLATFORMS=cpu MINICRL_FAST=1 $(TEST_XLA) $(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup --durations=15 --ignore=tests/grading

lab: $(STAMP)
	JAX_PLATFORMS=$(JAX_PLATFORMS) $(VENV)/bin/jupyter lab notebooks

bench: $(STAMP)
	$(RUN) $(PY) benchmarks/grid.py

figures: $(STAMP)
	$(RUN) $(PY) benchmarks/figures.py --out docs/front.png

# The course as a website in site/: the lessons executed in full mode (cached in .cache/site/,
# so a rebuild executes only the lessons whose notebook, minicrl/ or results files changed).
site: $(STAMP)
	$(RUN) $(PY) docs/build.py

clean:
	rm -rf runs .pytest_cache site

# Exercises: a learner works in workspace/ (git-ignored, never overwritten) and grades it there.
WORKSPACE := workspace
HANDOUT   := dist/minicrl-handout

workspace:
	@if [ -d $(WORKSPACE) ]; then echo "$(WORKSPACE)/ exists: your work is kept (delete it to start over)"; \
	else cp -r exercises $(WORKSPACE) && echo "copied exercises/ to $(WORKSPACE)/: edit the files there, then: make grade"; fi

grade: $(STAMP)
	@test -d $(WORKSPACE) || { echo "no $(WORKSPACE)/ yet: run 'make workspace' first"; exit 1; }
	$(RUN) $(PY) -m pytest tests/grading -q --tb=no -rN --impl $(WORKSPACE) --results-json $(WORKSPACE)/results.json

# A student copy: everything but the answers (solutions/, the grader's correct and mutated fixtures).
handout:
	rm -rf $(HANDOUT) && mkdir -p $(HANDOUT)
	git ls-files -co --exclude-standard | grep -vE '^(solutions/|tests/test_grader\.py|tests/test_autograder\.py|tests/grading/(fixtures/|mutants\.py|false_fail_rate\.py))' \
		| tar -cf - -T - | tar -xf - -C $(HANDOUT)
	@echo "student copy in $(HANDOUT)/ (no solutions/): cd $(HANDOUT) && make workspace && make grade"

# Gradescope: dist/autograder.zip (setup.sh, run_autograder, pinned versions, no solutions/).
# TIMEOUT: the assignment's timeout on Gradescope, in seconds (the grader stops 90 s before it).
TIMEOUT ?= 900
autograder: $(STAMP)
	TIMEOUT=$(TIMEOUT) $(PY) tests/grading/autograder/build.py
