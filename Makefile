VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

BENCH_STAMP := $(VENV)/.installed-bench
DOCS_STAMP := $(VENV)/.installed-docs

.PHONY: demo test lint docs wheel-test bench soak scenarios clean

# torch==2.13.0 first: the CPU wheel on this machine's disk. A bare "torch"
# requirement in a fresh venv would download a CUDA build of several GB.
$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	MPLBACKEND=Agg $(PY) -m drake_deepmpc run --out results

test: $(STAMP)
	MPLBACKEND=Agg $(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .

$(DOCS_STAMP): $(STAMP)
	$(PY) -m pip install --quiet -e '.[test,docs]'
	touch $(DOCS_STAMP)

# The reference site in build/docs (open build/docs/index.html): the API by
# autodoc, docs/ and README through MyST, the notebooks as committed (not
# executed). -W: a warning fails the build; tests/test_docs.py builds it so too.
docs: $(DOCS_STAMP)
	$(PY) -m sphinx -W --keep-going -q -c docs -b html . build/docs

# Build the wheel, install it in a fresh venv outside the checkout (torch
# first) and run drake-deepmpc and an import there; no .venv needed.
wheel-test:
	bash .ci/wheel

$(BENCH_STAMP): $(STAMP)
	$(PY) -m pip install --quiet -e '.[test,bench]'
	touch $(BENCH_STAMP)

# A benchmark, not a test: prints medians and p95, writes docs/benchmarks.md.
bench: $(BENCH_STAMP)
	$(PY) benchmarks/bench.py --write docs/benchmarks.md

# 20,000 samples with set-point changes and faults: memory and step-time drift.
soak: $(STAMP)
	$(PY) benchmarks/soak_report.py

scenarios: $(STAMP)
	MPLBACKEND=Agg $(PY) benchmarks/scenarios.py

clean:
	rm -rf results .pytest_cache build
