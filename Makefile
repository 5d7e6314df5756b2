# The two commands a new machine needs: `make serve` (the server with a demo session) and
# `make test` (the whole suite). Each makes its own virtual environment on first use.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
HOST ?= 127.0.0.1
PORT ?= 8000
VISER_PORT ?= 8080
# Two test modules at a time (each module's tests on one worker, its servers shared): the
# suite waits on servers, browsers and real-time streams much of the time. The 20 slowest
# tests are printed at the end of every run.
TEST_WORKERS ?= 2

.PHONY: serve test demo bench bench-busy lint clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e .
	touch $@

$(BIN)/.installed-test: $(BIN)/.installed pyproject.toml
	$(BIN)/pip install --quiet -e ".[test]"
	touch $@

serve: $(BIN)/.installed
	$(BIN)/handtune serve --demo --host $(HOST) --port $(PORT) --viser-port $(VISER_PORT)

test: $(BIN)/.installed-test
	bash scripts/install-chromium.sh
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile --durations=20

# A simulated participant and a trained decoder, into the store `make serve` opens: both show
# in the dashboard (Sessions, Tune) with the KF / MKF scores printed here.
demo: $(BIN)/.installed
	$(BIN)/handtune demo --data-dir sessions --preset amputee-emg --seed 0

bench: $(BIN)/.installed-test
	for b in bench/*.py; do case $$b in */under_load.py) continue;; esac; \
		echo "== $$b"; $(BIN)/python $$b || exit 1; done

# Each benchmark idle and with every core kept busy, its figures side by side (idle→busy).
bench-busy: $(BIN)/.installed-test
	for b in bench/*.py; do case $$b in */under_load.py|*/load.py|*/study.py) continue;; esac; \
		$(BIN)/python bench/under_load.py $$b || exit 1; done

lint: $(BIN)/.installed-test
	$(BIN)/ruff check backend tests bench

clean:
	rm -rf $(VENV) test-output
