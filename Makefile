# pake pipeline as a Makefile DAG. Each stage target is a stamp holding the artifact id; a stage
# command is a no-op when an artifact with the same id (config + inputs + robot spec) exists, so
# `make all` redoes only what is stale. Adding a stage is one rule.
#
#   make all                  # whole pipeline at PROFILE=local (creates .venv on first use)
#   make all PROFILE=smoke    # minutes; what CI runs
#   make all EPISODES=500     # a report of its own at 500 episodes per method (≈ 20 min on 2 cores)
#   make reproduce            # every stage retrained from scratch (artifacts/reproduce), nothing shipped used
#   make test                 # unit and integration tests (slow ones excluded)
#   make lint                 # ruff (style, imports, complexity ≤ 15), formatting, mypy on pake/

PROFILE ?= local
ARTIFACTS ?= artifacts
PYTHON ?= python3
WORKERS ?= 2
# Episodes per method in the report; empty: the profile's (200 at local, docs/evaluate.md).
EPISODES ?=

VENV := .venv
BIN := $(VENV)/bin
PAKE := $(BIN)/pake
# ARTIFACTS may contain spaces: target names escape them (make splits names at spaces), recipes
# quote the plain path (STAMP_DIR, "$@").
empty :=
space := $(empty) $(empty)
STAMP_DIR := $(ARTIFACTS)/.stamps/$(PROFILE)
STAMPS := $(subst $(space),\$(space),$(STAMP_DIR))
ROBOT := $(wildcard robot_description/*.toml robot_description/*.urdf)
CORE := $(shell find pake pake_cli stages -name '*.py' 2>/dev/null)
STAGE := --profile $(PROFILE) --artifacts-dir "$(ARTIFACTS)"
# The trained stages also take SHIPPED: empty uses what artifacts/pretrained/ ships (by id),
# --no-shipped (make reproduce) trains every stage itself.
SHIPPED ?=
TRAIN := $(STAGE) $(SHIPPED)
REPRODUCE_ARTIFACTS ?= artifacts/reproduce

.PHONY: all reproduce dataset knf llc hlc hlc-small ablation umi case-study report test test-slow test-numpy-floor lint bench venv clean-venv

all: report case-study

# The same DAG in its own artifact root, every trained stage from scratch (hours: see README.md).
reproduce:
	$(MAKE) all ARTIFACTS="$(REPRODUCE_ARTIFACTS)" SHIPPED=--no-shipped

venv: $(BIN)/.installed

# torch is pinned to the CPU build (2.13.0); a bare `torch` would pull a multi-GB CUDA build.
$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $@

# ---- stages -------------------------------------------------------------------------------
dataset: $(STAMPS)/dataset
$(STAMPS)/dataset: $(BIN)/.installed $(ROBOT) $(CORE)
	$(PAKE) gen-dataset $(STAGE) --workers $(WORKERS) --stamp "$@"

# The KNF reads the dataset by the id in its stamp. A KNF shipped in artifacts/pretrained/ with
# the same id counts as built; --resume continues a shipped or earlier shorter run of the config.
knf: $(STAMPS)/knf
$(STAMPS)/knf: $(STAMPS)/dataset $(CORE)
	$(PAKE) train-knf $(TRAIN) --dataset "$$(cat "$(STAMP_DIR)/dataset")" --resume --stamp "$@"

# The LLC trains for hours at the local profile, in legs (LEGS in stages/train_llc.py);
# --resume continues an interrupted run, shipped legs count as built.
llc: $(STAMPS)/llc
$(STAMPS)/llc: $(BIN)/.installed $(ROBOT) $(CORE)
	$(PAKE) train-llc $(TRAIN) --resume --stamp "$@"

# PAKE's HLC, trained on the LLC the (−)HLC run fine-tuned at z = 0 (--ablation), keeping the
# best of z = 0 and each phase's HLC on VALIDATION held-out episodes (docs/hlc.md).
STAGE3 = --knf "$$(cat "$(STAMP_DIR)/knf")" --llc "$$(cat "$(STAMP_DIR)/llc")"
# Validation episodes per candidate: 100 (≈ 1 min each on 2 cores), a handful at the smoke profile.
VALIDATION ?= $(if $(filter smoke,$(PROFILE)),4,100)
HLC3 = $(STAGE3) --ablation "$$(cat "$(STAMP_DIR)/ablation")" --set validation_episodes=$(VALIDATION)
hlc: $(STAMPS)/hlc
$(STAMPS)/hlc: $(STAMPS)/ablation $(CORE)
	$(PAKE) train-hlc $(TRAIN) $(HLC3) --resume --stamp "$@"

# HLC-small: the same stage 3 with the smaller HLC network (docs/hlc.md).
hlc-small: $(STAMPS)/hlc-small
$(STAMPS)/hlc-small: $(STAMPS)/ablation $(CORE)
	$(PAKE) train-hlc $(TRAIN) $(HLC3) --set size=small --resume --stamp "$@"

# The (−)HLC ablation: stage 3 without an HLC, the LLC fine-tuned at z = 0 for PAKE's LLC budget.
ablation: $(STAMPS)/ablation
$(STAMPS)/ablation: $(STAMPS)/knf $(STAMPS)/llc $(CORE)
	$(PAKE) train-hlc $(TRAIN) $(STAGE3) --set ablation=true --resume --stamp "$@"

# The Umi-on-Legs baseline's end-to-end policy (docs/baselines.md); hours at the local profile.
umi: $(STAMPS)/umi
$(STAMPS)/umi: $(BIN)/.installed $(ROBOT) $(CORE)
	$(PAKE) train-umi $(TRAIN) --stamp "$@"

# Table I with paired differences, Table II, violins, Fig. 5 and report.md (kind "report"), every
# method on the same episodes; VBC runs the pretrained LLC's legs with a DLS arm.
METHOD = --method
# Its stamp names EPISODES, so that `make all EPISODES=500` after `make all` runs its own report.
report: $(STAMPS)/report$(EPISODES:%=-%)
$(STAMPS)/report$(EPISODES:%=-%): $(STAMPS)/hlc $(STAMPS)/hlc-small $(STAMPS)/ablation $(STAMPS)/umi $(CORE)
	$(PAKE) evaluate $(STAGE) --stamp "$@" $(if $(EPISODES),--set episodes=$(EPISODES)) \
		$(METHOD) "PAKE=$$(cat "$(STAMP_DIR)/hlc")" $(METHOD) "HLC-small=$$(cat "$(STAMP_DIR)/hlc-small")" \
		$(METHOD) "(-)HLC=$$(cat "$(STAMP_DIR)/ablation")" \
		$(METHOD) "VBC=$$(cat "$(STAMP_DIR)/llc")" $(METHOD) "Umi-on-Legs=$$(cat "$(STAMP_DIR)/umi")"

# The case study (paper Sec. IV-C, Fig. 6): 30 s of Lissajous velocity commands, three EE
# trajectories one after another.
case-study: $(STAMPS)/case-study
$(STAMPS)/case-study: $(STAMPS)/hlc $(CORE)
	$(PAKE) case-study $(STAGE) --hlc "$$(cat "$(STAMP_DIR)/hlc")" --stamp "$@"

# ---- checks -------------------------------------------------------------------------------
# ruff's rules, the complexity gate (C901) among them, and mypy's settings are in pyproject.toml.
lint: $(BIN)/.installed
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

test: $(BIN)/.installed
	$(BIN)/python -m pytest -q

test-slow: $(BIN)/.installed
	$(BIN)/python -m pytest -q -m slow

# The lowest NumPy that pyproject.toml declares (numpy>=2.0), shadowing the venv's newer one, on
# the tests that exercise the array code (kinematics, MDP terms and their replay, the flow).
NUMPY_FLOOR := $(shell sed -n 's/.*"numpy>=\([0-9.]*\)".*/\1/p' pyproject.toml)
NUMPY_FLOOR_DIR := .numpy-floor
test-numpy-floor: $(BIN)/.installed
	$(BIN)/pip install --quiet --upgrade --no-deps --target $(NUMPY_FLOOR_DIR) 'numpy==$(NUMPY_FLOOR).*'
	PYTHONPATH=$(NUMPY_FLOOR_DIR) $(BIN)/python -c 'import numpy; assert numpy.__version__.startswith("$(NUMPY_FLOOR)."), numpy.__version__; print("numpy", numpy.__version__)'
	PYTHONPATH=$(NUMPY_FLOOR_DIR) $(BIN)/python -m pytest -q tests/test_kinematics.py tests/test_mdp.py \
		tests/test_mdp_replay.py tests/test_knf_model.py tests/test_self_collision.py tests/test_config.py

bench: $(BIN)/.installed
	$(PAKE) bench fk

clean-venv:
	rm -rf $(VENV)
