# Two commands on a fresh machine: `make demo` and `make test`. Both create .venv first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

LOCK := requirements.lock
LOCK_VENV ?= /tmp/darwin-lock-venv

.PHONY: venv demo test lint bench lock clean

# Every package comes from the lock (pip constraints): the versions the tests passed with.
$(STAMP): pyproject.toml $(LOCK)
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -c $(LOCK) --upgrade pip
	# torch 2.13.0 is the CPU build; a bare `torch` would pull a CUDA build of several GB.
	$(BIN)/pip install -c $(LOCK) torch==2.13.0
	$(BIN)/pip install -c $(LOCK) -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/darwin demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

# Re-resolve pyproject.toml's ranges from scratch in a throwaway venv and pin the result in the lock.
lock:
	rm -rf $(LOCK_VENV) && $(PY) -m venv $(LOCK_VENV)
	$(LOCK_VENV)/bin/pip install --upgrade pip
	$(LOCK_VENV)/bin/pip install torch==2.13.0
	$(LOCK_VENV)/bin/pip install '.[dev]'
	{ sed -n '/^#/p' $(LOCK); $(LOCK_VENV)/bin/pip freeze --all --exclude darwin-edge; } > $(LOCK).new
	! grep -inE '^(nvidia|triton|cuda)' $(LOCK).new || { echo "a CUDA package got into the lock"; rm $(LOCK).new; exit 1; }
	mv $(LOCK).new $(LOCK) && rm -rf $(LOCK_VENV) build *.egg-info
	@echo "pinned $$(grep -vc '^#' $(LOCK)) packages in $(LOCK)"

clean:
	rm -rf $(VENV) runs build *.egg-info
