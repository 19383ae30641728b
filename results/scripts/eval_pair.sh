#!/usr/bin/env bash
# Evaluate a trained MoE run against a trained MLP run the way the paper's Fig. 4 does, and the MoE's routing:
#
#   MOE=/tmp/runs/go2_rough/<moe run> MLP=/tmp/runs/go2_rough/<mlp run> bash results/scripts/eval_pair.sh
#
# 1. fig4:          both runs, NUM_ENVS robots split evenly over the four fault modes, faults from reset,
#                   STEPS policy steps with auto-resets, MoE routed by its own classifier (deployment setting).
# 1b. fig4_oracle:  the same comparison with the MoE given the paper's oracle inputs: routed by the fault label
#                   and fed the observed base velocity (the authors' released policies; the MLP is unchanged).
# 2. route_label:   the MoE routed by the ground-truth fault label instead (same robots, same seed).
# 3. onset_cls / onset_label: faults start mid-episode (random onset); the classifier's accuracy and detection
#                   delay, and the reward gap to label routing.
# 4. fig4_gate:     the deployment setting with the classifier's confidence gate (--classifier-min-prob GATE).
# 5. fig4_mirror:   Fig. 4 with the mirrors: the six modes no_fail, LF, LH, LH+RH, RF, RH; RF and RH through the
#                   left-right mirror (--mirror classifier for the MoE, by the fault label for the MLP).
# Every eval directory (metrics.json, compare.json, per_env*.csv, violin plots) is named <step>_it<K> after the
# MoE run's latest checkpoint K (so a later checkpoint's evaluation does not collide with an earlier one) and
# copied under $OUT/eval.
set -uo pipefail
OUT=${OUT:-/tmp/out}
NUM_ENVS=${NUM_ENVS:-8192}
STEPS=${STEPS:-1000}
GATE=${GATE:-0.5}
: "${MOE:?set MOE to the MoE run directory}" "${MLP:?set MLP to the MLP run directory}"
K=$(ls "$MOE"/model_*.pt 2>/dev/null | sed 's/.*model_\([0-9]*\)\.pt/\1/' | sort -n | tail -n 1)
[[ -n $K ]] || { echo "eval_pair.sh: no model_*.pt in $MOE" >&2; exit 2; }
# ONLY="fig4 onset_cls" runs just those steps (default: all seven); each step's directory is copied to $OUT/eval as
# soon as it is written, so a call cut short by its time limit still returns the finished steps.
ONLY=${ONLY:-fig4 fig4_oracle route_label onset_cls onset_label fig4_gate fig4_mirror}
mkdir -p "$OUT/eval"
step() {
  local name=$1; shift
  [[ " $ONLY " == *" $name "* ]] || return 0
  local t0=$SECONDS
  echo "== faultloco-play $* --name ${name}_it$K"
  python -m faultloco.cli.play "$@" --name "${name}_it$K" 2>&1 | grep -v "^\s*$" | tail -n 14
  cp -r "$MOE/eval/${name}_it$K" "$OUT/eval/" 2>/dev/null
  echo "== ${name}_it$K: $((SECONDS - t0)) s"
}
step fig4 --run "$MOE" --compare "$MLP" --num-envs "$NUM_ENVS" --steps "$STEPS"
step fig4_oracle --run "$MOE" --compare "$MLP" --routing label --velocity-input true --num-envs "$NUM_ENVS" \
  --steps "$STEPS"
step route_label --run "$MOE" --routing label --num-envs "$NUM_ENVS" --steps "$STEPS"
step onset_cls --run "$MOE" --routing classifier --onset random --num-envs "$NUM_ENVS" --steps "$STEPS"
step onset_label --run "$MOE" --routing label --onset random --num-envs "$NUM_ENVS" --steps "$STEPS"
step fig4_gate --run "$MOE" --routing classifier --classifier-min-prob "$GATE" --num-envs "$NUM_ENVS" --steps "$STEPS"
step fig4_mirror --run "$MOE" --compare "$MLP" --routing classifier --mirror classifier --num-envs "$NUM_ENVS" \
  --steps "$STEPS"
