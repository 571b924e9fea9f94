# rx90 — two commands a new user needs:
#   make demo   set up .venv and run the whole pipeline on the virtual RX90B (artefacts/ and figures)
#   make test   set up .venv and run the test suite (make test-fast: without the end-to-end tests)
# `make all` runs the pipeline make-style: each stage is skipped when its outputs are recorded
# against the same input and config hashes (rx90 checks the hashes; make checks timestamps). A
# stage skipped by hash touches its output, so after `touch configs/...` one `make all` re-checks
# the stages and the next one has nothing to do.

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
RX90 := $(VENV)/bin/rx90
STAMP := $(VENV)/.rx90-installed
OUT := artefacts
ROBOT := configs/robots/rx90b.yaml

.PHONY: demo test test-fast all venv bench diagnosis-study fleet-study seam-ceiling compensation real-arm clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[test]'
	touch $(STAMP)

# The test files on both cores (one worker per file keeps the module fixtures shared), the longest
# files first (tests/conftest.py LONGEST_FIRST; xdist's reordering by number of tests would undo it):
# 4.9 min instead of about 8 on 2 cores.
# The report page's test renders it in Debian's headless Chromium (the one system package the tests need).
CHROMIUM := /usr/bin/chromium
$(CHROMIUM):
	apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium > /dev/null

test: $(STAMP) $(CHROMIUM)
	$(PY) -m pytest -n 2 --dist loadfile --no-loadscope-reorder --durations=15

# Everything but the end-to-end tests (@pytest.mark.slow: the virtual robot or whole stages for
# seconds each): under a minute on 2 cores, for the edit-test loop.
test-fast: $(STAMP)
	$(PY) -m pytest -n 2 --dist loadfile --no-loadscope-reorder -m "not slow"

demo: $(STAMP)
	$(MAKE) --no-print-directory all
	@echo "demo: artefacts and figures in $(OUT)/"

SEAMS := line corner_follow corner_follow_g2 corner_fixed
# the seam make demo compensates and welds (issue 33)
COMPENSATED := corner_fixed
# The virtual RX90B's hidden effects in every measurement: soft joints 1-3 (lowest mode near 10 Hz, drawn
# with this robot), as the real arm has (thesis 5.4.1); the identified model is rigid, as the thesis's,
# until fit-flexibility.
PLANT ?= elasticity
comma := ,
PLANT_EFFECTS = $(if $(PLANT),--effects $(PLANT))
MEAS := $(OUT)/measure
PARAMS := $(OUT)/identify/params.parquet
FLEX := $(OUT)/flexibility/flexibility.json
# the tap fit's first pass, through the identified model with the config's cabinet (the closed loop
# fit-tracking needs elastic joints to fit; FLEX is the tap fitted again through the fitted closed loop)
FLEX_FIRST := $(OUT)/flexibility_first/flexibility.json
# the model the simulations use: the identified parameters with the closed loop (cabinet timing and
# interpolation, c0 per friction model) fitted on the tracking error of the validation record and of
# a calibration run (rx90 fit-tracking)
MODEL := $(OUT)/tracking/params.parquet

# The pipeline on the virtual RX90B, in the order an engineer would run it on the real robot:
# Stribeck plateaus -> friction fit; excitation design -> excitation measurement -> identification
# -> validation on another trajectory; an impact test -> joint flexibility; seams simulated on the
# identified model with its elastic joints and its closed loop fitted on the tracking error of the
# validation record and a calibration run, and "welded" on the virtual robot; then the LTV check, a
# diagnosis of a measurement with a hidden effect, and the line at 100-500 mm/s rigid and elastic.
# the digest of rx90's own sources (rx90.artefacts.code_digest), rewritten only when it changes: the
# stages' roots below depend on it, so `make all` re-runs the pipeline after a change of code (each
# stage's own check, is_up_to_date, compares the digest its artefact recorded, too)
CODE := $(OUT)/.rx90-code
$(CODE): FORCE $(STAMP)
	@mkdir -p $(OUT) && $(PY) -c "from rx90.artefacts import code_digest; print(code_digest())" > $@.tmp && \
	  if cmp -s $@.tmp $@; then rm -f $@.tmp; else mv $@.tmp $@; fi
FORCE:
.PHONY: FORCE

all: $(OUT)/configs/rx90b.config-check.json $(OUT)/configs/puma560.config-check.json \
     $(OUT)/friction/friction.parquet $(OUT)/excite/trajectory.parquet $(PARAMS) $(OUT)/validate/validation.json \
     $(foreach s,$(SEAMS),$(OUT)/simulate/$(s).summary.json $(OUT)/simulate/priors/$(s).summary.json $(MEAS)/seams/seam_$(s).parquet) \
     $(OUT)/ltv/line.summary.json $(OUT)/diagnose/diagnosis.json \
     $(OUT)/simulate/line_speeds/line.summary.json $(OUT)/simulate/line_speeds_flexible/line.summary.json \
     $(OUT)/max_speed/line.max_speed.json $(OUT)/sweep/sweep.summary.json $(OUT)/seam_ceiling/study.json \
     $(MEAS)/compensated/seam_$(COMPENSATED).parquet $(OUT)/report.html

$(OUT)/configs/%.config-check.json: configs/robots/%.yaml $(CODE)
	$(RX90) config check $< --out $(OUT)/configs

# joint friction (thesis 3.6): about 1 minute to measure, 15 s to fit
$(MEAS)/stribeck/stribeck.parquet: $(ROBOT) $(CODE)
	$(RX90) measure stribeck --robot $(ROBOT) $(PLANT_EFFECTS) --seed 1 --out $(MEAS)/stribeck

$(OUT)/friction/friction.parquet: $(MEAS)/stribeck/stribeck.parquet $(ROBOT)
	$(RX90) fit-friction --data $< --robot $(ROBOT) --out $(OUT)/friction

# excitation trajectory (thesis 4.4.1). The measurement runs the designed trajectory committed in
# configs/trajectories/ (made by the `rx90 excite` line below, `make trajectory` writes it anew): the
# optimiser's path depends on the machine's floating-point rounding, so a trajectory designed on another
# CPU is another, equally valid one and every number after it would move. The demo designs one beside it
# (30 random trajectories, 2 starts; the default 100 and 4 take about 2.5 minutes) to show the stage.
TRAJECTORY := configs/trajectories/rx90b_excitation.parquet
$(OUT)/excite/trajectory.parquet: $(ROBOT) $(CODE)
	$(RX90) excite --robot $(ROBOT) --random-count 30 --starts 2 --out $(OUT)/excite

trajectory: $(OUT)/excite/trajectory.parquet
	cp $< $(TRAJECTORY)

# 4 periods x 8 repeats on the virtual robot (thesis 4.4.2), and a different trajectory to validate on
$(MEAS)/excitation/excitation.parquet: $(TRAJECTORY) $(ROBOT)
	$(RX90) measure excitation --robot $(ROBOT) $(PLANT_EFFECTS) --trajectory $< --repeats 8 --seed 2 --out $(MEAS)/excitation

$(MEAS)/validation/excitation.parquet: $(ROBOT) $(CODE)
	$(RX90) measure excitation --robot $(ROBOT) $(PLANT_EFFECTS) --repeats 4 --seed 3 --out $(MEAS)/validation

$(PARAMS): $(MEAS)/excitation/excitation.parquet $(OUT)/friction/friction.parquet $(ROBOT)
	$(RX90) identify --robot $(ROBOT) --data $< --friction $(OUT)/friction/friction.parquet --out $(OUT)/identify

$(OUT)/validate/validation.json: $(PARAMS) $(MEAS)/validation/excitation.parquet
	$(RX90) validate --robot $(ROBOT) --params $(PARAMS) --data $(MEAS)/validation/excitation.parquet --out $(OUT)/validate

# seams of thesis 5.5: predicted on the identified model with its identified elastic joints (the focal
# point on the link side), and measured on the virtual robot (resolver side, as a robot log is)
$(OUT)/simulate/%.summary.json: configs/seams/%.yaml $(MODEL) $(FLEX) $(MEAS)/seams/seam_%.parquet
	$(RX90) simulate --seam $< --robot $(ROBOT) --params $(MODEL) --flexibility $(FLEX) --compare $(MEAS)/seams/seam_$*.parquet \
	  --out $(OUT)/simulate

# the same seams predicted by the unidentified model (the config's priors and its prior elastic joints),
# against the same measurement: what identification buys (issue 17)
$(OUT)/simulate/priors/%.summary.json: configs/seams/%.yaml $(ROBOT) $(MEAS)/seams/seam_%.parquet
	$(RX90) simulate --seam $< --robot $(ROBOT) --flexible --compare $(MEAS)/seams/seam_$*.parquet --out $(OUT)/simulate/priors

$(MEAS)/seams/seam_%.parquet: configs/seams/%.yaml $(ROBOT) $(CODE)
	$(RX90) measure seam --seam $< --robot $(ROBOT) $(PLANT_EFFECTS) --seed 4 --out $(MEAS)/seams

# issue 33, a program that passes: the arm's geometry calibrated on 160 held poses (CALIBRATION_POSES) read by a (virtual) laser
# tracker, less the identified static sag (rx90 measure poses, rx90 fit-kinematics); the seam's program
# compensated for the static sag and the closed loop's path error with that geometry (rx90 compensate),
# and welded on the robot (rx90 measure seam --program: its true focal point, as the tracker sees it)
$(MEAS)/poses/poses.parquet: $(ROBOT) $(CODE)
	$(RX90) measure poses --robot $(ROBOT) $(PLANT_EFFECTS) --seed 12 --out $(MEAS)/poses

$(OUT)/kinematics/kinematics.json: $(MEAS)/poses/poses.parquet $(PARAMS) $(FLEX)
	$(RX90) fit-kinematics --data $< --robot $(ROBOT) --params $(PARAMS) --flexibility $(FLEX) --out $(OUT)/kinematics

$(OUT)/compensate/$(COMPENSATED).program.parquet: configs/seams/$(COMPENSATED).yaml $(MODEL) $(FLEX) $(OUT)/kinematics/kinematics.json
	$(RX90) compensate --seam $< --robot $(ROBOT) --params $(MODEL) --flexibility $(FLEX) \
	  --kinematics $(OUT)/kinematics/kinematics.json --out $(OUT)/compensate

$(MEAS)/compensated/seam_$(COMPENSATED).parquet: configs/seams/$(COMPENSATED).yaml $(OUT)/compensate/$(COMPENSATED).program.parquet
	$(RX90) measure seam --seam $< --program $(OUT)/compensate/$(COMPENSATED).program.parquet --robot $(ROBOT) \
	  $(PLANT_EFFECTS) --seed 4 --out $(MEAS)/compensated

# the perturbation method (thesis 5.3) against the nonlinear model on the line
$(OUT)/ltv/line.summary.json: configs/seams/line.yaml $(MODEL)
	$(RX90) preprocess --seam $< --robot $(ROBOT) --params $(MODEL) --out $(OUT)/ltv
	$(RX90) simulate --seam $< --robot $(ROBOT) --params $(MODEL) --method ltv --ltv $(OUT)/ltv/line.ltv.h5 --check --out $(OUT)/ltv

# a measurement with a hidden effect (Coulomb friction) that the identified model lacks, on the same plant
$(MEAS)/hidden/excitation.parquet: $(ROBOT) $(CODE)
	$(RX90) measure excitation --robot $(ROBOT) --repeats 2 --seed 5 --effects coulomb$(if $(PLANT),$(comma)$(PLANT)) --out $(MEAS)/hidden

$(OUT)/diagnose/diagnosis.json: $(MEAS)/hidden/excitation.parquet $(PARAMS)
	$(RX90) diagnose --robot $(ROBOT) --params $(PARAMS) --data $< --out $(OUT)/diagnose

# joint flexibility (beyond the thesis's rigid model): an impact test on the virtual robot (its elastic
# joints are invisible in the resolver logs above), their stiffness fitted through the identified model's
# closed loop (the elastic joints chosen by the data; about a minute), and the line at 100-500 mm/s, rigid and with the identified elastic joints
$(MEAS)/tap/tap.parquet: $(ROBOT) $(CODE)
	$(RX90) measure tap --robot $(ROBOT) $(PLANT_EFFECTS) --seed 6 --out $(MEAS)/tap

# a static load test (every transmission's stiffness, the coupled wrist's 5 and 6 too, which the tap's
# 40 Hz band cannot see): three held poses x six load axes (forces along the world axes at the focal
# point, moments about the tool axes), each in the cycle -w, 0, +w, 0, -w of 0.5 s held states;
# the laser tracker's three reflectors, load cell and resolvers averaged per state. 45 s of plant
# time, about 4 s; the static estimates go into flexibility/1 beside the tap fit's (joints 1-4 keep
# the tap's; 5 and 6 enter the model's vectors once its closed loop accepts an elastic coupled wrist)
$(MEAS)/static/static_load.parquet: $(ROBOT) $(CODE)
	$(RX90) measure static-load --robot $(ROBOT) $(PLANT_EFFECTS) --seed 7 --out $(MEAS)/static

# Two passes: the tap's output error runs through the model's closed loop, whose velocity loop damps the
# rotors the blow sets ringing; with the config's cabinet gains (a real cabinet's differ by tens of
# percent) the fit moves that difference into the joints' stiffness and damping. So a first pass with
# the config's cabinet gives fit-tracking its elastic joints, and the tap is fitted again through the
# closed loop fit-tracking found (MODEL: its gains, delay, pre-sliding), which every later stage uses.
$(FLEX_FIRST): $(MEAS)/tap/tap.parquet $(MEAS)/static/static_load.parquet $(PARAMS)
	$(RX90) fit-flexibility --data $< --robot $(ROBOT) --params $(PARAMS) --static $(MEAS)/static/static_load.parquet \
	  --out $(OUT)/flexibility_first

$(FLEX): $(MEAS)/tap/tap.parquet $(MEAS)/static/static_load.parquet $(MODEL)
	$(RX90) fit-flexibility --data $< --robot $(ROBOT) --params $(MODEL) --static $(MEAS)/static/static_load.parquet \
	  --out $(OUT)/flexibility

# the closed loop fitted on the tracking error (thesis 2.3's cabinet and 3.8.3's hand-tuned c0): the
# cabinet's computation delay and interpolator tangents over the whole logs, then c0 per friction model
# after starts, stops and reversals, for the pre-sliding laws LuGre and Masing; on 40 s of the
# validation record (speeds nearer the seams' than the identification's) and two calibration runs,
# the laser off, elsewhere in the cell (configs/seams/calibration.yaml: three tight corners, its wrist
# turns show the cabinet; configs/seams/calibration_gentle.yaml: wide g2 corners, the wrist creeping
# and reversing slowly). About 37 closed-loop runs, 2 min
$(MEAS)/calibration/seam_calibration.parquet: configs/seams/calibration.yaml $(ROBOT) $(CODE)
	$(RX90) measure seam --seam $< --robot $(ROBOT) $(PLANT_EFFECTS) --seed 8 --out $(MEAS)/calibration

$(MEAS)/calibration/seam_calibration_gentle.parquet: configs/seams/calibration_gentle.yaml $(ROBOT) $(CODE)
	$(RX90) measure seam --seam $< --robot $(ROBOT) $(PLANT_EFFECTS) --seed 9 --out $(MEAS)/calibration

CALIBRATION := $(MEAS)/calibration/seam_calibration.parquet $(MEAS)/calibration/seam_calibration_gentle.parquet
$(MODEL): $(MEAS)/validation/excitation.parquet $(CALIBRATION) $(PARAMS) $(FLEX_FIRST)
	$(RX90) fit-tracking --data $(MEAS)/validation/excitation.parquet $(foreach c,$(CALIBRATION),--data $(c)) \
	  --robot $(ROBOT) --params $(PARAMS) --flexibility $(FLEX_FIRST) --out $(OUT)/tracking

$(OUT)/simulate/line_speeds/line.summary.json: configs/seams/line.yaml $(MODEL)
	$(RX90) simulate --seam $< --robot $(ROBOT) --params $(MODEL) --speed 100,200,300,400,500 --out $(OUT)/simulate/line_speeds

$(OUT)/simulate/line_speeds_flexible/line.summary.json: configs/seams/line.yaml $(MODEL) $(FLEX)
	$(RX90) simulate --seam $< --robot $(ROBOT) --params $(MODEL) --flexibility $(FLEX) \
	  --speed 100,200,300,400,500 --out $(OUT)/simulate/line_speeds_flexible

# the highest speed of the line within tolerance (the speed-scaled LTV model, confirmed nonlinear)
$(OUT)/max_speed/line.max_speed.json: configs/seams/line.yaml $(MODEL)
	$(RX90) max-speed --seam $< --robot $(ROBOT) --params $(MODEL) --out $(OUT)/max_speed

# the cell-planning answer: the four seams x 9 speeds x 5 workpiece placements on a local Dask cluster
empty :=
space := $(empty) $(empty)
SEAM_FILES := $(subst $(space),$(comma),$(foreach s,$(SEAMS),configs/seams/$(s).yaml))
$(OUT)/sweep/sweep.summary.json: $(foreach s,$(SEAMS),configs/seams/$(s).yaml) configs/cells/cell.yaml $(MODEL)
	$(RX90) sweep --seams $(SEAM_FILES) --speeds 100:500:50 --placements configs/cells/cell.yaml --robot $(ROBOT) \
	  --params $(MODEL) --workers 2 --out $(OUT)/sweep

# one self-contained page of the whole run
$(OUT)/report.html: $(OUT)/validate/validation.json $(OUT)/diagnose/diagnosis.json $(OUT)/sweep/sweep.summary.json \
     $(OUT)/seam_ceiling/study.json \
     $(foreach s,$(SEAMS),$(OUT)/simulate/$(s).summary.json $(OUT)/simulate/priors/$(s).summary.json) \
     $(OUT)/max_speed/line.max_speed.json $(MEAS)/compensated/seam_$(COMPENSATED).parquet
	$(RX90) report $(OUT) --out $@ --readme docs/demo.md --front README.md
	cp $(OUT)/sweep/sweep_map.png docs/demo_sweep_map.png

# The real KUKA KR 300 R2500 ultra with 200 kg (data/kuka_kr300, TU Kaiserslautern, MIT; issue 28): its
# controller's logs imported, the model identified on run A, validated on run B (and the config's CAD
# priors beside it), the cabinet fitted on run A and run B's following error predicted from its
# reference alone, the counterbalance found by diagnose on a config without it (and nothing named by the
# identified model with it on the other run), the transmission stiffness of
# axes 1-3 from the link-side encoders (against the authors' published values), and the report.
# `make real-arm VALIDATION=FILE.mat` validates and predicts another run of the same kind instead of B.
KR300 := configs/robots/kr300.yaml
REAL := $(OUT)/real_arm
FIT_RUN := data/kuka_kr300/run_A.mat
VALIDATION ?= data/kuka_kr300/run_B.mat
FIT_LOG = $(REAL)/import/fit/$(basename $(notdir $(FIT_RUN))).parquet
PREDICT_LOG = $(REAL)/import/predict/$(basename $(notdir $(VALIDATION))).parquet
# the KR 300 controller's .mat fields: motor-encoder and link-side angles [deg], drive torques (motor side),
# the reference and the position error; the controller's zero differs from the DH zero on axes 2 and 3
KR300_IMPORT = --robot $(KR300) --time $(1):rec.time_cont --positions $(1):rec.act_pos_mot_deg --position-unit deg \
  --joint-offset 0,-90,90,0,0,0 --torques $(1):rec.act_torque_abs_nm --torque-side motor \
  --velocities $(1):rec.act_vel_mot_deg_per_s --velocity-unit deg/s --link-positions $(1):rec.act_pos_se_deg \
  --link-joints 1,2,3 --references $(1):rec.ref_pos_deg --position-errors $(1):rec.error_pos_deg

real-arm: $(STAMP)
	$(RX90) import $(call KR300_IMPORT,$(FIT_RUN)) --out $(REAL)/import/fit
	$(RX90) import $(call KR300_IMPORT,$(VALIDATION)) --out $(REAL)/import/predict
	$(RX90) identify --robot $(KR300) --data $(FIT_LOG) --out $(REAL)/identify
	$(RX90) validate --robot $(KR300) --params $(REAL)/identify/params.parquet --data $(PREDICT_LOG) --verdict --out $(REAL)/validate
	$(RX90) export --urdf $(REAL)/export/kr300_identified.urdf --params $(REAL)/identify/params.parquet --robot $(KR300) --out $(REAL)/export
	$(RX90) simulate --trajectory $(PREDICT_LOG) --fit-cabinet-on $(FIT_LOG) --robot $(KR300) \
	  --params $(REAL)/identify/params.parquet --out $(REAL)/closed_loop
	$(PY) -c "import sys, yaml; c = yaml.safe_load(open(sys.argv[1])); c.pop('spring'); yaml.safe_dump(c, open(sys.argv[2], 'w'), sort_keys=False)" \
	  $(KR300) $(REAL)/kr300_without_counterbalance.yaml
	$(RX90) diagnose --robot $(REAL)/kr300_without_counterbalance.yaml --data $(FIT_LOG) --out $(REAL)/diagnose
	$(RX90) diagnose --robot $(KR300) --params $(REAL)/identify/params.parquet --data $(PREDICT_LOG) --out $(REAL)/diagnose_complete
	$(RX90) fit-flexibility --robot $(KR300) --data $(FIT_LOG) --predict $(PREDICT_LOG) --published 4.58e6,7.52e6,4.10e6 \
	  --out $(REAL)/flexibility
	$(PY) benchmarks/real_arm_summary.py --artefacts $(REAL) --readme docs/real_arm.md --front README.md
	$(RX90) report $(REAL) --out $(REAL)/report.html

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b; done

# Blind diagnosis (issues 17, 29): a new virtual robot per run (its model identified on a clean run, its baseline),
# 66 runs, every third without hidden effect, the others one at a drawn magnitude, diagnosed against the baseline
# (an impact test in each, its quick form: about an hour on 2 workers);
# the table in docs/diagnosis.md's diagnosis-study block. STUDY_SEED: any seed (the robots follow from it).
STUDY_SEED ?= 20261224
diagnosis-study: $(STAMP)
	$(PY) benchmarks/study_diagnosis.py --out $(OUT)/diagnosis_study --seed $(STUDY_SEED) --runs 66 --clean-every 3 \
	  --workers 2 --tap quick --readme docs/diagnosis.md

# The demo's claim on a fleet of robots nobody tuned on (issue 29): per robot seed the whole flow of `make
# demo` (measure, fit-friction, identify, validate, fit-flexibility, fit-tracking of the identified model
# and of the priors on the same logs, the four seams predicted and measured), one Dask task per robot;
# the table in docs/virtual_robot.md's fleet-study block. Choose the seeds after the code is frozen, e.g.
# `make fleet-study SEEDS=$$(date +%j)00:$$(date +%j)12`; about ten CPU-minutes per robot with the demo's
# records (RECORDS=short: about a third of that, shorter records).
SEEDS ?= 1000:1012
WORKERS ?= 2
RECORDS ?= full
fleet-study: $(STAMP)
	$(PY) benchmarks/study_fleet.py --seeds $(SEEDS) --workers $(WORKERS) --records $(RECORDS) --out $(OUT)/fleet_study \
	  --readme docs/virtual_robot.md

# What limits the seam prediction (issue 17): the demo's seams predicted by the priors, the identified
# model, the virtual robot's true parameters in the model's form (the truth read to score only), and
# both with friction removed from plant and model; the table in docs/diagnosis.md's seam-ceiling block (30 s).
seam-ceiling: $(OUT)/seam_ceiling/study.json

# issue 33: the demo seams compensated for the demo's model (rx90 compensate's functions) and every step's
# program welded on the demo robot and on two other robots whose elastic joints are refitted (tap + static
# load) with the demo robot's rigid-body model: about 6 minutes on 2 cores
compensation: $(OUT)/compensation/study.json

$(OUT)/compensation/study.json: $(MODEL) $(FLEX) $(PARAMS) benchmarks/study_compensation.py
	$(PY) benchmarks/study_compensation.py --params $(MODEL) --flexibility $(FLEX) --identified $(PARAMS) \
	  --robot-seeds 9017,101,202 --out $(OUT)/compensation

$(OUT)/seam_ceiling/study.json: $(MODEL) $(FLEX) $(foreach s,$(SEAMS),$(MEAS)/seams/seam_$(s).parquet) benchmarks/study_seam_ceiling.py
	$(PY) benchmarks/study_seam_ceiling.py --artefacts $(OUT) --out $(OUT)/seam_ceiling --params $(MODEL) --flexibility $(FLEX) \
	  --readme docs/diagnosis.md

clean:
	rm -rf $(OUT)
