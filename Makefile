# The two commands of the README: `make demo` and `make test`. Both set up .venv/ first, idempotently:
# the install re-runs only when pyproject.toml or constraints.txt change.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-$(shell cat pyproject.toml constraints.txt scripts/ensure_system_packages.sh package-lock.json | sha256sum | cut -c1-16)
CACHE  ?= .cache
OUT    ?= out

export OMP_NUM_THREADS ?= 2

.PHONY: setup demo test test-slow test-all test-order bench bench-collection evaluate evaluate-quick rooms corpus train clean

setup: $(STAMP)

$(STAMP):
	@bash scripts/ensure_system_packages.sh
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install -q --disable-pip-version-check -c constraints.txt -e '.[test,orchestration]'
	@# the Khronos glTF validator (package.json) for the export tests, in .venv/node; its test skips without it
	@if command -v npm >/dev/null; then mkdir -p $(VENV)/node && cp package.json package-lock.json $(VENV)/node/ \
		&& npm ci --prefix $(VENV)/node --no-audit --no-fund --loglevel=error; \
	else echo "npm not found: the glTF validator is not installed (its test is skipped)"; fi
	@rm -f $(VENV)/.installed-*
	@touch $@

# the whole pipeline on a shipped sample room with the shipped checkpoints: 2 people doing sit, lie, stand
demo: setup
	$(VENV)/bin/scenemotion populate data/scenes/apartment_0.ply --actions sit,lie,stand --samples 2 --seed 0 --out $(OUT) --cache $(CACHE)
	@echo "outputs: $(OUT)/apartment_0/sit-lie-stand_seed0/sample_*/{motion.npz,preview.png,motion.glb,motion.bvh}, $(OUT)/apartment_0/room.glb, $(OUT)/report.json, $(OUT)/frames/"

test: setup
	$(PY) -m pytest

# an empty slow selection (pytest exit code 5, "no tests collected") is not a failure
test-slow: setup
	$(PY) -m pytest -m slow; rc=$$?; if [ $$rc -eq 5 ]; then echo "no slow tests"; exit 0; fi; exit $$rc

test-all: setup
	$(PY) -m pytest -m "slow or not slow"

# the tests whose modules share fixtures (servers, clusters, populated rooms), in reversed order: each test
# owns its outputs, so the order must not matter
test-order: setup
	$(PY) -m pytest --reverse tests/test_orchestration.py tests/test_populate.py tests/test_jobs.py

bench: setup
	$(PY) benchmarks/preprocess.py --repeat 2
	$(PY) benchmarks/body.py
	$(PY) benchmarks/corpus.py

# Dask throughput of populate_collection: 1 vs 2 workers, the cached rerun, overhead, memory (run alone)
bench-collection: setup
	$(PY) benchmarks/collection.py

# the paper's tables on the corpus' test rooms (needs `make corpus`); about 19 min on 2 cores
evaluate: setup
	$(VENV)/bin/scenemotion evaluate --rooms test --corpus corpus --out eval --cache $(CACHE)

evaluate-quick: setup
	$(VENV)/bin/scenemotion evaluate --rooms test --corpus corpus --out eval-quick --cache $(CACHE) --quick

# the default training corpus (6 rooms x 3 min); the tests build a much smaller one themselves
corpus: setup
	$(VENV)/bin/scenemotion corpus build --out corpus --cache $(CACHE)

# retrain every network on the corpus (checkpoints + sidecars into data/checkpoints)
train: corpus
	$(PY) -m scenemotion.anchors.train --corpus corpus --cache $(CACHE)
	$(PY) -m scenemotion.planning.train --corpus corpus --cache $(CACHE)
	$(PY) -m scenemotion.completion.train --corpus corpus --cache $(CACHE)

rooms: setup
	$(PY) scripts/make_sample_rooms.py

clean:
	rm -rf $(CACHE) $(OUT) .pytest_cache .scenemotion eval eval-quick
