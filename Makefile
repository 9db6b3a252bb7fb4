# The two commands of the README: `make demo` and `make test`. Both set up .venv/ first, idempotently:
# the install re-runs only when pyproject.toml or constraints.txt change.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-$(shell cat pyproject.toml constraints.txt scripts/ensure_system_packages.sh | sha256sum | cut -c1-16)
CACHE  ?= .cache
OUT    ?= out

export OMP_NUM_THREADS ?= 2

.PHONY: setup demo test test-slow test-all bench rooms corpus clean

setup: $(STAMP)

$(STAMP):
	@bash scripts/ensure_system_packages.sh
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install -q --disable-pip-version-check -c constraints.txt -e '.[test]'
	@rm -f $(VENV)/.installed-*
	@touch $@

# the stages that exist so far, on the shipped sample rooms: preprocess, anchors, planned paths
demo: setup
	$(VENV)/bin/scenemotion preprocess data/scenes/living_0.ply data/scenes/bedroom_0.ply data/scenes/apartment_0.ply --cache $(CACHE)
	$(VENV)/bin/scenemotion anchors data/scenes/apartment_0.ply --actions sit,lie,stand --samples 3 --seed 0 --out $(OUT)/anchors --cache $(CACHE)
	$(VENV)/bin/scenemotion plan data/scenes/apartment_0.ply --from 2.4,0.4 --to 6.0,3.7 --paths 5 --method neural --seed 0 --out $(OUT)/paths --cache $(CACHE)

test: setup
	$(PY) -m pytest

# an empty slow selection (pytest exit code 5, "no tests collected") is not a failure
test-slow: setup
	$(PY) -m pytest -m slow; rc=$$?; if [ $$rc -eq 5 ]; then echo "no slow tests"; exit 0; fi; exit $$rc

test-all: setup
	$(PY) -m pytest -m "slow or not slow"

bench: setup
	$(PY) benchmarks/preprocess.py --repeat 2
	$(PY) benchmarks/body.py
	$(PY) benchmarks/corpus.py

# the default training corpus (6 rooms x 3 min); the tests build a much smaller one themselves
corpus: setup
	$(VENV)/bin/scenemotion corpus build --out corpus --cache $(CACHE)

rooms: setup
	$(PY) scripts/make_sample_rooms.py

clean:
	rm -rf $(CACHE) $(OUT) .pytest_cache
