#!/usr/bin/env bash
# The paper's Fig. 5: MoE against MLP at each actor size, evaluated the Fig. 4 way (NUM_ENVS robots split over
# the fault modes, faults from reset, STEPS policy steps with auto-resets), then one box plot of them all.
#
#   PAIRS="large:/tmp/runs/A:/tmp/runs/B medium:/tmp/runs/C:/tmp/runs/D small:/tmp/runs/E:/tmp/runs/F" \
#     bash results/scripts/eval_sizes.sh
#
# Each PAIRS entry is SIZE:MOE_RUN:MLP_RUN. For each size two evaluations: fig5_oracle_<size>_it<K> (the MoE
# routed by the fault label and fed the observed velocity, as the released policies are) and fig5_<size>_it<K>
# (the MoE routed by its own classifier on the estimated velocity), K being the MoE run's latest checkpoint.
# SETTINGS="oracle" runs only the first; PLAY_ARGS adds faultloco-play arguments (e.g. "--device cpu"). Copies every eval directory under $OUT/eval_sizes and writes
# $OUT/eval_sizes/fig5{,_oracle}.png and .md.
set -uo pipefail
OUT=${OUT:-/tmp/out}
NUM_ENVS=${NUM_ENVS:-8192}
STEPS=${STEPS:-1000}
SETTINGS=${SETTINGS:-"oracle deploy"}
read -ra play_args <<<"${PLAY_ARGS:-}"
: "${PAIRS:?set PAIRS to SIZE:MOE_RUN:MLP_RUN entries}"
here=$(dirname "$0")
mkdir -p "$OUT/eval_sizes"
oracle=() deploy=()
for pair in $PAIRS; do
  IFS=: read -r size moe mlp <<<"$pair"
  K=$(ls "$moe"/model_*.pt 2>/dev/null | sed 's/.*model_\([0-9]*\)\.pt/\1/' | sort -n | tail -n 1)
  [[ -n $K ]] || { echo "eval_sizes.sh: no model_*.pt in $moe" >&2; exit 2; }
  for setting in $SETTINGS; do
    if [[ $setting == oracle ]]; then name=fig5_oracle_${size}_it$K; extra=(--routing label --velocity-input true)
    else name=fig5_${size}_it$K; extra=(); fi
    echo "== $name"
    python -m faultloco.cli.play --run "$moe" --compare "$mlp" "${extra[@]}" "${play_args[@]}" --num-envs "$NUM_ENVS" --steps "$STEPS" \
      --name "$name" 2>&1 | grep -v "^\s*$" | tail -n 8
    cp -r "$moe/eval/$name" "$OUT/eval_sizes/"
    rm -f "$OUT/eval_sizes/$name"/per_env*.csv  # rewritten by the command; too many files to return
    if [[ $setting == oracle ]]; then oracle+=("$size=$OUT/eval_sizes/$name/compare.json")
    else deploy+=("$size=$OUT/eval_sizes/$name/compare.json"); fi
  done
done
status=0  # a setting left out of SETTINGS is no failure
if (( ${#oracle[@]} )); then python "$here/plot_sizes.py" --out "$OUT/eval_sizes/fig5_oracle" "${oracle[@]}" || status=1; fi
if (( ${#deploy[@]} )); then python "$here/plot_sizes.py" --out "$OUT/eval_sizes/fig5" "${deploy[@]}" || status=1; fi
exit $status
