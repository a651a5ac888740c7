# Two commands set up a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test install bench clean experiments pretrain insertion

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

# Reinstall when the dependency list changes.
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q -e ".[test]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m tacsim.cli.demo

test: $(STAMP)
	$(BIN)/python -m pytest tests

# The T3 paper's experiments on tacsim data -> experiments/REPORT.md (QUICK=1: <= 15 min; default <= 90 min on
# 2 cores; python experiments/run.py --scale gpu for paper-like sizes).
experiments: $(STAMP)
	$(BIN)/python experiments/run.py $(if $(filter-out 0,$(QUICK)),--scale quick,)

# The tacsim-pretrained T3-tiny (configs/pretrain/): data, phase I (print-weighted MAE), phase II (simulation
# labels) -> runs/tacsim_phase1/final, runs/tacsim_phase2/final. Resumes where it stopped (40.9 min from a fresh clone on 2 cores, 2026-12-25: docs/t3.md).
pretrain: $(STAMP)
	test -f out/pretrain/data/index.json || $(BIN)/tacsim generate --plan configs/pretrain/data_plan.yaml --out out/pretrain/data --workers 2
	OMP_WAIT_POLICY=PASSIVE $(BIN)/t3 pretrain --config configs/pretrain/phase1_mae.yaml $(if $(wildcard runs/tacsim_phase1/checkpoints),--resume,)
	OMP_WAIT_POLICY=PASSIVE $(BIN)/t3 pretrain --config configs/pretrain/phase2_multitask.yaml $(if $(wildcard runs/tacsim_phase2/checkpoints),--resume,)

# The T3 paper's insertion experiment in simulation (docs/insertion.md): demonstrations, three behaviour-cloned
# policies (no touch, a T3 encoder from scratch, the tacsim-pretrained one from `make pretrain`), evaluation
# -> out/insertion/REPORT.md. Resumes where it stopped. SEEDS="0 1 2": every policy cloned with each training seed
# (mean ± std in the report; each further seed ~35 min on 2 cores).
SEEDS ?= 0
insertion: pretrain
	OMP_WAIT_POLICY=PASSIVE $(BIN)/tacsim insertion --out out/insertion --checkpoint runs/tacsim_phase2/final --seeds $(SEEDS)

bench: $(STAMP)
	for b in bench/*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info out
