#!/usr/bin/env bash
# Trains the issue-6 baselines (configs/baselines/*.yaml and configs/nonseparated.yaml) one
# after another, then builds the report over the curriculum run and every baseline run.
#
#   scripts/train_baselines.sh                      # all of them, then the report
#   scripts/train_baselines.sh laser_only rgb_only  # a subset, by name, then the report
#   scripts/train_baselines.sh --list               # the names, in training order
#
# Run it AFTER the main curriculum (python -m terranav_jax.train): the baselines load the
# curriculum's frozen stage-1 pose module (runs/curriculum-latest/stage1_pose), and
# pose_image_point loads its stages 1-3. Environment variables:
#   PYTHON=.venv/bin/python   the interpreter
#   NICE=                     a prefix for every python command, e.g. NICE="nice -n 19"
#   RUNS=runs                 where the runs go (out_dir) and are looked up
#   POSE_SRC=$RUNS/curriculum-latest/stage1_pose   the frozen pose module of every baseline
#   CURRICULUM=$RUNS/curriculum-latest             the curriculum run given to the report
#   REPORT_OUT=report         the report's folder; REPORT=0 skips the report
#   REPORT_ARGS="--evaluate"  extra report arguments (--evaluate runs the Table V / VII evaluations)
#   TRAIN_ARGS=               extra key=value overrides for every training run
# Table / figure rows each run fills (see terranav_jax/report/build.py):
#   Table VI + Fig. 7 (flat_obstacle): difenet, difenet_no_lstm, vgg16, resnet18, resnet50
#   Table VII (test scenes a-e, --evaluate): laser_only, rgb_only, pose_image, pose_point,
#     pose_image_point (else the curriculum's stage4_full fills that row)
#   Table IV + Fig. 6: nonseparated (non-separated) against the curriculum run (separated)
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-.venv/bin/python}
NICE=${NICE:-}
RUNS=${RUNS:-runs}
POSE_SRC=${POSE_SRC:-$RUNS/curriculum-latest/stage1_pose}
CURRICULUM=${CURRICULUM:-$RUNS/curriculum-latest}
REPORT_OUT=${REPORT_OUT:-report}
REPORT_ARGS=${REPORT_ARGS:---evaluate}
TRAIN_ARGS=${TRAIN_ARGS:-}

ALL=(difenet difenet_no_lstm vgg16 resnet18 resnet50 laser_only rgb_only pose_image pose_point pose_image_point
     nonseparated)

config_of() {  # name -> config file
  if [[ $1 == nonseparated ]]; then echo configs/nonseparated.yaml; else echo "configs/baselines/$1.yaml"; fi
}
run_name_of() {  # name -> the run's `name:` (its folder is $RUNS/<run name>-latest)
  if [[ $1 == nonseparated ]]; then echo nonseparated; else echo "baseline_$1"; fi
}

if [[ ${1:-} == --list ]]; then printf '%s\n' "${ALL[@]}"; exit 0; fi
if [[ ${1:-} == -h || ${1:-} == --help ]]; then sed -n '2,25p' "$0"; exit 0; fi
NAMES=("$@")
[[ ${#NAMES[@]} -eq 0 ]] && NAMES=("${ALL[@]}")
for n in "${NAMES[@]}"; do
  [[ -f $(config_of "$n") ]] || { echo "unknown baseline '$n' (choose from: ${ALL[*]})" >&2; exit 2; }
done

failed=()
for n in "${NAMES[@]}"; do
  cfg=$(config_of "$n")
  over=("out_dir=$RUNS")
  if [[ $n != nonseparated ]]; then
    over+=("load.pose=$POSE_SRC")
    if [[ $n == pose_image_point ]]; then
      over+=("load.image=$CURRICULUM/stage2_image" "load.point=$CURRICULUM/stage3_point"
             "load.policy=$CURRICULUM/stage2_image")
    fi
  fi
  # shellcheck disable=SC2206
  over+=($TRAIN_ARGS)
  echo "=== [$(date +%H:%M:%S)] training $n ($cfg) ==="
  # a failed baseline does not stop the others (listed at the end; the exit status is 1)
  $NICE "$PYTHON" -m terranav_jax.train --config "$cfg" --no-progress "${over[@]}" || failed+=("$n")
done

status=0
if [[ ${#failed[@]} -gt 0 ]]; then echo "FAILED to train: ${failed[*]}" >&2; status=1; fi
if [[ ${REPORT:-1} == 0 ]]; then exit $status; fi
inputs=()
[[ -e $CURRICULUM/config.yaml ]] && inputs+=("$CURRICULUM")
for n in "${ALL[@]}"; do
  d=$RUNS/$(run_name_of "$n")-latest
  [[ -e $d/config.yaml ]] && inputs+=("$d")
done
echo "=== [$(date +%H:%M:%S)] report over: ${inputs[*]} ==="
# shellcheck disable=SC2086
$NICE "$PYTHON" -m terranav_jax.report "${inputs[@]}" --out "$REPORT_OUT" $REPORT_ARGS || status=$?
exit $status
