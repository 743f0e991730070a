# rdt-jax: every target sets up its own virtual environment (.venv) first.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
RDT    := $(VENV)/bin/rdt
STAMP  := $(VENV)/.installed
DATA   ?= ../shared/data/sequences
OUT    ?= outputs
SEQ    ?=

.PHONY: help venv test demo eval clean convert-nanotrack train-matching

## make help: these targets and their options (the Makefile's ## comments)
help:
	@grep -E '^## ' $(MAKEFILE_LIST) | sed -e 's/^## make /make /' -e 's/^## /    /'

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q --no-compile -e '.[test]'
	@touch $(STAMP)

## make venv: only the virtual environment (.venv) with the package and its pinned dependencies
venv: $(STAMP)

## make test: the whole test suite (under 10 minutes on 2 CPU cores). XLA programs are
## cached on disk (.jax-cache/), so the many processes the suite starts (CLI tests, workers)
## compile each jitted function once (every program, however quick to compile: a clean clone
## ran the suite in 8:10 against 8:24-8:41 with a 0.2 s floor); delete the folder to start cold.
## Compiling is most of the suite's time, so it runs in two parts at once: the tests marked
## `exact` (bit-identity the docs promise, per-frame time) in one process compiled with
## XLA's full optimisation, as users run the tracker (its report, in .test-exact.log, is
## printed after the other's); the rest in two workers with XLA's backend (LLVM)
## optimisations off, the same programs built faster (tests/test_compile_mode.py: the boxes
## agree to rounding). It fails if either part fails. A plain `pytest tests` runs
## everything optimised.
TEST_ENV := JAX_COMPILATION_CACHE_DIR=$(CURDIR)/.jax-cache JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0
test: $(STAMP)
	@$(TEST_ENV) JAX_DISABLE_MOST_OPTIMIZATIONS=0 $(PY) -m pytest -p no:cacheprovider --durations=5 \
	  -m exact tests > .test-exact.log 2>&1 & exact=$$!; trap 'kill $$exact 2>/dev/null; exit 130' INT TERM; \
	$(TEST_ENV) JAX_DISABLE_MOST_OPTIMIZATIONS=1 $(PY) -m pytest -n 2 --dist worksteal --durations=15 \
	  -m "not exact" tests; rest=$$?; \
	wait $$exact; ex=$$?; echo "--- the tests marked exact (full optimisation):"; cat .test-exact.log; \
	if [ $$rest -ne 0 ]; then exit $$rest; fi; exit $$ex

## make demo [SEQ=path]: track the shipped clip (or SEQ) with the shipped weights
demo: $(STAMP)
	$(RDT) demo $(if $(SEQ),--seq "$(SEQ)") --output-dir $(OUT)/demo

## make eval [VARIANT=v MATCHER=m JOBS=n NAME=n DATA=dir]: one-pass evaluation on DATA
## (default ../shared/data/sequences) with rdt's defaults (the best shipped matcher and its
## variant; 1 job), e.g. VARIANT=ml MATCHER=ncc JOBS=2
## -> outputs/eval/NAME (default: the variant; JOBS: worker processes)
VARIANT ?=
MATCHER ?=
JOBS ?=
NAME ?=
eval: $(STAMP)
	$(RDT) eval $(DATA) --output-dir $(OUT)/eval $(if $(VARIANT),--variant $(VARIANT)) $(if $(MATCHER),--matcher $(MATCHER)) $(if $(JOBS),--jobs $(JOBS)) $(if $(NAME),--name $(NAME))

# --data for the scripts, where DATA is given (their own default is the same folder)
DATA_ARG = $(if $(filter command line environment,$(origin DATA)),--data "$(DATA)")

## make convert-nanotrack: regenerate rdt_jax/weights/nanotrack_v2.npz from the ONNX files
convert-nanotrack: $(STAMP)
	$(PY) experiments/convert_nanotrack.py

## make clean: remove the outputs (OUT=outputs) and the test logs; runs/ and reports/ are kept
clean:
	@case "$(OUT)" in ""|.|./|/|..|../|docs*|rdt_jax*|experiments*|tests*|integrations*|.git*|runs|reports) \
	  echo "make clean: OUT=$(OUT) holds the sources or results, not outputs: refused"; exit 2;; esac
	rm -rf $(OUT) .pytest_cache .test-exact.log

## make train-policy [MATCHER=ncc POLICY_CONFIG=experiments/configs/policy.py POLICY_ARGS="key=value ..."
##                    POLICY_WORKDIR=runs/policy-M DATA=root]: resumable (rerun to go on); a run of other
## settings needs its own POLICY_WORKDIR (a workdir holding another run's settings is refused)
POLICY_CONFIG ?= experiments/configs/policy.py
PMATCHER ?= $(or $(MATCHER),ncc)
POLICY_WORKDIR ?= runs/policy-$(PMATCHER)
train-policy: $(STAMP)
	$(PY) experiments/train_policy.py --config $(POLICY_CONFIG) --workdir "$(POLICY_WORKDIR)" $(if $(filter command line environment,$(origin DATA)),--data "$(DATA)") matcher=$(PMATCHER) $(POLICY_ARGS)

## make smoke: seconds-long matching and policy training on synthetic sequences (the configs
## the tests use) -> runs/smoke-matching, runs/smoke-policy; a rerun resumes them (and ends
## at once when they finished); a first look at the trainers' output before a long run
SMOKE_DATA := $(OUT)/smoke-data
.PHONY: smoke
smoke: $(STAMP)
	$(PY) -c "from rdt_jax import synthetic; synthetic.write_smoke_sequences('$(SMOKE_DATA)')"
	$(PY) experiments/train_matching.py --config=experiments/configs/matching_smoke.py --workdir=runs/smoke-matching
	$(PY) experiments/train_policy.py --config experiments/configs/policy_smoke.py --workdir runs/smoke-policy --data "$(SMOKE_DATA)"

## make policy-bank [MATCHER=xcorr_nano ROLLOUTS=20 BANK_ARGS="key=value ..." FIT_ARGS="--steps 3000 ..." DATA=root]:
## collect an offline state bank by rollouts on the training sequences (resumable: rerun to
## add chunks), then fit a policy to it -> runs/bank-M/policy_M.npz (rdt_jax/policy_bank.py);
## BANK_ARGS go after the recipe's policy_extra=3 policy_softmax=True (a key given again wins)
ROLLOUTS ?= 20
BANK_RECIPE := policy_extra=3 policy_softmax=True
BANK_ARGS ?=
FIT_ARGS ?=
BMATCHER ?= $(or $(MATCHER),xcorr_nano)
.PHONY: policy-bank train-policy internal-comparison ablation-interval
policy-bank: $(STAMP)
	$(PY) experiments/policy_bank.py collect --workdir runs/bank-$(BMATCHER) --rollouts $(ROLLOUTS) $(DATA_ARG) matcher=$(BMATCHER) $(BANK_RECIPE) $(BANK_ARGS)
	$(PY) experiments/policy_bank.py fit --bank runs/bank-$(BMATCHER) --out runs/bank-$(BMATCHER)/policy_$(BMATCHER).npz matcher=$(BMATCHER) $(BANK_RECIPE) $(BANK_ARGS) $(FIT_ARGS)

## make internal-comparison [MATCHER=ncc] [POLICY=file.npz] [SEQUENCES="Couple Girl"] [DATA=root] [TAG=t]:
## rdt / ml / rand / single / oracle on validation (rdt uses the shipped policy of the matcher
## unless POLICY is given; SEQUENCES: a few of them, for a first look) -> reports/internal_M[_TAG];
## a run with SEQUENCES or POLICY and no TAG is tagged "first-look" / "policy", so that it does
## not replace the full run's report
POLICY ?=
SEQUENCES ?=
TAG ?=
COMPARE_ARGS = $(if $(POLICY),--policy-weights $(POLICY)) $(if $(SEQUENCES),--sequences $(SEQUENCES)) $(DATA_ARG)
CTAG = $(or $(TAG),$(if $(SEQUENCES),first-look,$(if $(POLICY),policy)))
internal-comparison: $(STAMP)
	$(PY) experiments/internal_comparison.py --matcher $(PMATCHER) $(COMPARE_ARGS) $(if $(CTAG),--tag $(CTAG))

## make ablation-interval [MATCHER=ncc] [POLICY=file.npz] [SEQUENCES=...] [DATA=root]: the
## paper's Table 4 (K = 20, 50, 100, 300)
ablation-interval: $(STAMP)
	for k in 20 50 100 300; do $(PY) experiments/internal_comparison.py --matcher $(PMATCHER) --variants rdt ml --interval $$k --tag $(if $(CTAG),$(CTAG)_)K$$k $(COMPARE_ARGS) || exit 1; done

## make policy-seeds [MATCHER=xcorr_nano SEEDS="0 1 2 3 4" EPISODES=80 SEED_ARGS="key=value ..." SEED_TAG=T]:
## the shipped policies' recipe (lr=0.003 policy_extra=3 reward=iou policy_softmax=True
## iou_steps=8; SEED_ARGS go after it, and a key given again wins) once per seed (runs/policy-M[-T]-seedS; resumable: rerun to go
## on), the seeds' policies stacked into one ensemble (runs/policy-M[-T]-ensemble.npz), then
## `rdt` on validation for every seed and for the ensemble (reports/internal_M_[T_]seedS, _ensemble);
## SEED_TAG names a variant of the recipe (its own runs and reports); SEED_EVAL: options of
## the evaluations (internal_comparison.py's, e.g. "--interval 20" for a recipe trained at K = 20;
## give it with a SEED_TAG, or its reports replace the recipe's)
SEEDS     ?= 0 1 2 3 4
EPISODES  ?= 80
SEED_RECIPE := lr=0.003 policy_extra=3 reward=iou policy_softmax=True iou_steps=8
SEED_ARGS ?=
SEED_TAG  ?=
SEED_EVAL ?=
SMATCHER  ?= $(or $(MATCHER),xcorr_nano)
SRUN      := runs/policy-$(SMATCHER)$(if $(SEED_TAG),-$(SEED_TAG))
STAG      := $(if $(SEED_TAG),$(SEED_TAG)_)
.PHONY: policy-seeds
policy-seeds: $(STAMP)
	for s in $(SEEDS); do $(PY) experiments/train_policy.py --workdir $(SRUN)-seed$$s matcher=$(SMATCHER) $(SEED_RECIPE) $(SEED_ARGS) episodes=$(EPISODES) seed=$$s || exit 1; done
	$(PY) experiments/average_policy.py --ensemble --out $(SRUN)-ensemble.npz $(foreach s,$(SEEDS),$(SRUN)-seed$(s)/policy_$(SMATCHER).npz)
	for s in $(SEEDS); do $(PY) experiments/internal_comparison.py --matcher $(SMATCHER) --variants rdt --policy-weights $(SRUN)-seed$$s/policy_$(SMATCHER).npz --tag $(STAG)seed$$s $(SEED_EVAL) || exit 1; done
	$(PY) experiments/internal_comparison.py --matcher $(SMATCHER) --variants rdt --policy-weights $(SRUN)-ensemble.npz --tag $(STAG)ensemble $(SEED_EVAL)

## make vot-test: `vot test rdt` (VOT toolkit 0.9, TraX) in its own venv, .venv-vot (Python 3.11)
PYTHON311 ?= python3.11
VOT_VENV  := .venv-vot
VOT_STAMP := $(VOT_VENV)/.installed

$(VOT_STAMP): pyproject.toml
	@test -x $(VOT_VENV)/bin/python || $(PYTHON311) -m venv $(VOT_VENV)
	$(VOT_VENV)/bin/python -m pip install -q --upgrade pip
	$(VOT_VENV)/bin/python -m pip install -q vot-toolkit==0.9 attributee==0.1.9 vot-trax -e .
	@touch $(VOT_STAMP)

.PHONY: vot-test
vot-test: $(VOT_STAMP)
	$(VOT_VENV)/bin/vot --registry integrations/vot/trackers.ini test rdt > $(VOT_VENV)/vot-test.log 2>&1; \
	  status=$$?; tail -n 5 $(VOT_VENV)/vot-test.log; \
	  if [ $$status -ne 0 ] || ! grep -q "Test concluded successfuly" $(VOT_VENV)/vot-test.log; then \
	    echo "vot-test: FAILED (log: $(VOT_VENV)/vot-test.log)"; exit 1; fi; \
	  echo "vot-test: OK (log: $(VOT_VENV)/vot-test.log)"

## make train-matching [MATCHER=xcorr|ycnn|xcorr_nano] [TRAIN_ARGS='--config.max_minutes=30']
##                      [MATCHING_CONFIG=experiments/configs/matching.py]: train the
## matching network; resumes from the latest checkpoint in runs/matching-$(MATCHER)/
.PHONY: export-matching
TRAIN_MATCHER = $(or $(MATCHER),xcorr)
TRAIN_ARGS ?=
MATCHING_CONFIG ?= experiments/configs/matching.py
train-matching: $(STAMP)
	$(PY) experiments/train_matching.py --config=$(MATCHING_CONFIG) --config.matcher=$(TRAIN_MATCHER) --workdir=runs/matching-$(TRAIN_MATCHER) $(TRAIN_ARGS)

## make export-matching [MATCHER=xcorr|ycnn|xcorr_nano] [FORCE=1]: weights of the latest checkpoint to
## runs/matching-$(MATCHER)/$(MATCHER)_last.npz, and the best-validation weights to
## rdt_jax/weights/$(MATCHER).npz if they beat NCC on the validation sequences
export-matching: $(STAMP)
	$(PY) experiments/train_matching.py --config=$(MATCHING_CONFIG) --config.matcher=$(TRAIN_MATCHER) --workdir=runs/matching-$(TRAIN_MATCHER) --export_only
	$(PY) experiments/train_matching.py --config=$(MATCHING_CONFIG) --config.matcher=$(TRAIN_MATCHER) --workdir=runs/matching-$(TRAIN_MATCHER) --ship $(if $(FORCE),--force)

## make peers [PEERS="csrt nanotrack" PEERS_SEQ=ALL]: OpenCV's trackers (CSRT, KCF, MIL, MOSSE,
## MedianFlow, TLD, TrackerNano) through our evaluator on the validation sequences (PEERS_SEQ:
## VALIDATION, ALL or names), in their own venv (.venv-peers: no JAX needed)
PEERS_VENV  := .venv-peers
PEERS_STAMP := $(PEERS_VENV)/.installed
PEERS       ?= csrt kcf mil mosse medianflow tld nanotrack
PEERS_SEQ   ?= VALIDATION

$(PEERS_STAMP): pyproject.toml
	@test -x $(PEERS_VENV)/bin/python || $(PYTHON) -m venv $(PEERS_VENV)
	$(PEERS_VENV)/bin/python -m pip install -q --upgrade pip
	$(PEERS_VENV)/bin/python -m pip install -q opencv-contrib-python-headless==5.1.0.95 numpy==2.4.6 tqdm==4.70.1
	$(PEERS_VENV)/bin/python -m pip install -q --no-deps -e .
	@touch $(PEERS_STAMP)

.PHONY: peers peers-venv
## make peers-venv: only the peers' virtual environment (.venv-peers, opencv-contrib)
peers-venv: $(PEERS_STAMP)

peers: $(PEERS_STAMP)
	$(PEERS_VENV)/bin/python experiments/peers.py --peers $(PEERS) --sequences $(PEERS_SEQ) --data $(DATA)

## make bench [OURS=nanotrack-single] [PEERS='csrt nanotrack'] [PROTOCOLS='ope tre sre']
##            [BENCH_SEQ=VALIDATION|ALL|ATTRIBUTED|names] [DATA=root] [FORCE=1]: OTB protocols, cached in
## results/bench/<tracker>/<protocol>/<sequence>.npz (a rerun computes only what is missing)
OURS      ?= nanotrack-single
# peers only when PEERS is given (make peers has its own default list)
PEERS_B   := $(if $(filter command line environment,$(origin PEERS)),$(PEERS))
PROTOCOLS ?= ope tre sre
BENCH_SEQ ?= VALIDATION
.PHONY: bench report
bench: $(STAMP)
	$(if $(OURS),$(PY) experiments/bench.py --ours $(OURS) --protocols $(PROTOCOLS) --sequences $(BENCH_SEQ) $(DATA_ARG) $(if $(FORCE),--force),)
	$(if $(PEERS_B),$(MAKE) peers-venv && $(PEERS_VENV)/bin/python experiments/bench.py --peers $(PEERS_B) --protocols $(PROTOCOLS) --sequences $(BENCH_SEQ) $(DATA_ARG) $(if $(FORCE),--force),)

## make report [EXTERNAL=dir-of-OTB-result-folders] [DATA=root]: runs what the cache lacks, then writes
## reports/REPORT.md with its figures. OPE for every tracker below; TRE and SRE for the
## *_DEEP ones (the others cost about an hour each on 2 CPU cores); per-attribute OPE on
## the sequences of ../shared/data/otb_attributes.csv for trackers not trained on them.
REPORT_SEQ        ?= VALIDATION
REPORT_OURS       ?= nanotrack-single nanotrack-ml nanotrack-rdt ncc-ml xcorr-ml
REPORT_OURS_DEEP  ?= nanotrack-single nanotrack-rdt
REPORT_OURS_ATTR  ?= nanotrack-single nanotrack-ml ncc-ml
REPORT_PEERS      ?= nanotrack csrt kcf mil mosse medianflow tld
REPORT_PEERS_DEEP ?= nanotrack csrt kcf mosse medianflow
EXTERNAL          ?=
# a bench step that skips a run (one error line, exit 2) still lets the report be written: it marks what is missing
report: $(STAMP) $(PEERS_STAMP)
	@$(if $(EXTERNAL),test -d "$(EXTERNAL)" || { echo "make report: EXTERNAL=$(EXTERNAL) is not a folder"; exit 2; })
	-$(PY) experiments/bench.py --ours $(REPORT_OURS) --protocols ope --sequences $(REPORT_SEQ) $(DATA_ARG)
	-$(PY) experiments/bench.py --ours $(REPORT_OURS_DEEP) --protocols tre sre --sequences $(REPORT_SEQ) $(DATA_ARG)
	-$(PY) experiments/bench.py --ours $(REPORT_OURS_ATTR) --protocols ope --sequences ATTRIBUTED $(DATA_ARG)
	-$(PEERS_VENV)/bin/python experiments/bench.py --peers $(REPORT_PEERS) --protocols ope --sequences $(REPORT_SEQ) $(DATA_ARG)
	-$(PEERS_VENV)/bin/python experiments/bench.py --peers $(REPORT_PEERS_DEEP) --protocols tre sre --sequences $(REPORT_SEQ) $(DATA_ARG)
	-$(PEERS_VENV)/bin/python experiments/bench.py --peers $(REPORT_PEERS) --protocols ope --sequences ATTRIBUTED $(DATA_ARG)
	$(PY) experiments/report.py --sequences $(REPORT_SEQ) --protocols ope tre sre $(DATA_ARG) \
	  --trackers $(addprefix rdt-,$(REPORT_OURS)) $(addprefix cv2-,$(REPORT_PEERS)) \
	  --attr-trackers $(addprefix rdt-,$(REPORT_OURS_ATTR)) $(addprefix cv2-,$(REPORT_PEERS)) \
	  $(if $(EXTERNAL),--external $(EXTERNAL)) --out reports \
	  --commands "make report REPORT_SEQ=$(REPORT_SEQ)" \
	  --note "Main tables and plots: the $(REPORT_SEQ) sequences (experiments/configs/splits.py); no tracker here trained on them." \
	  --note "TRE and SRE ran for $(REPORT_OURS_DEEP) (ours) and $(REPORT_PEERS_DEEP) (OpenCV) only: each costs about 23x the frames of OPE, about an hour per slow tracker on 2 CPU cores." \
	  --note "Attribute plots: OPE on the sequences of otb_attributes.csv, for trackers that never trained on them ($(REPORT_OURS_ATTR) and the OpenCV peers); xcorr and the policies trained on most of these sequences and are left out there." \
	  --note "fps: updates per second of tracker time on this shared machine, image decoding and each run's first update excluded; the trackers ran at different times under different load, so compare speed with docs/peers.md (one process, interleaved rounds)."
