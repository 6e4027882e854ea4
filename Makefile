# One-command entry points. Each target sets up .venv first (only when requirements change).
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup demo test bench lint clean

$(STAMP): requirements.txt tools/setup.sh
	bash tools/setup.sh
	touch $@

setup: $(STAMP)

demo: setup
	$(PY) -m demo

test: setup
	$(PY) -m ruff check .
	$(PY) -m pytest -q

bench: setup
	$(PY) -m benchmarks

lint: setup
	$(PY) -m ruff check .

clean:
	rm -rf outputs data/synthetic
