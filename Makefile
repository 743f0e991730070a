# rdt-jax: every target sets up its own virtual environment (.venv) first.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
RDT    := $(VENV)/bin/rdt
STAMP  := $(VENV)/.installed
DATA   ?= ../shared/data/sequences
OUT    ?= outputs
SEQ    ?=

.PHONY: venv test demo eval clean convert-nanotrack train-matching

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@touch $(STAMP)

venv: $(STAMP)

## make test: the whole test suite (under 10 minutes on 2 CPU cores)
test: $(STAMP)
	$(PY) -m pytest tests

## make demo [SEQ=path]: track the shipped clip (or SEQ) with the shipped weights
demo: $(STAMP)
	$(RDT) demo $(if $(SEQ),--seq $(SEQ)) --output-dir $(OUT)/demo

## make eval [VARIANT=ml MATCHER=ncc]: one-pass evaluation on ../shared/data
VARIANT ?=
MATCHER ?=
eval: $(STAMP)
	$(RDT) eval $(DATA) --output-dir $(OUT)/eval $(if $(VARIANT),--variant $(VARIANT)) $(if $(MATCHER),--matcher $(MATCHER))

## make convert-nanotrack: regenerate rdt_jax/weights/nanotrack_v2.npz from the ONNX files
convert-nanotrack: $(STAMP)
	$(PY) experiments/convert_nanotrack.py

clean:
	rm -rf $(OUT) .pytest_cache
