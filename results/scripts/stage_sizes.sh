#!/usr/bin/env bash
# Stage the Fig. 5 runs as evaluable run directories in DEST (default .fig5, which .git/info/exclude should
# ignore; carry it to the GPU machine and point eval_sizes.sh at it):
# - Large pair: a checkpoint from git history, made policy-only (default: the fourth session's at iteration
#   186, commit 7b5e079);
# - Medium / Small pairs: the committed runs of SIZES_DIR (default results/runs/go2_rough_sizes_seed42/;
#   SIZES_DIR= stages the Large pair alone).
#
#   bash results/scripts/stage_sizes.sh [DEST]      # run in the repository root, with the venv active
#   # the go2_rough_release Large pair at iteration 323 (twenty-second session), alone:
#   LARGE_REV=07dee8c LARGE_DIR=results/runs/go2_rough_release_pair_seed42 LARGE_ITER=323 \
#     LARGE_RUNS="2026-12-22_10-24-29_moe_large_pair 2026-12-22_10-28-50_mlp_large_pair" SIZES_DIR= \
#     bash results/scripts/stage_sizes.sh .fig5r
set -euo pipefail
dest=${1:-.fig5}
large_rev=${LARGE_REV:-7b5e079}
large_dir=${LARGE_DIR:-results/runs/2026-12-13_h200_solo4}
large_iter=${LARGE_ITER:-186}
large_runs=${LARGE_RUNS:-"2026-12-13_23-52-06_moe_large_pair 2026-12-13_23-55-47_mlp_large_pair"}
sizes_dir=${SIZES_DIR-results/runs/go2_rough_sizes_seed42}
mkdir -p "$dest"
for run in $large_runs; do
  mkdir -p "$dest/$run"
  for f in run.json resolved_agent.yaml resolved_task.yaml; do git show "$large_rev:$large_dir/$run/$f" >"$dest/$run/$f"; done
  tmp=$(mktemp)
  git show "$large_rev:$large_dir/$run/model_$large_iter.pt.xz" | xz -dc >"$tmp"
  python -c "import sys; from faultloco.runners import policy_only_checkpoint as w; w(sys.argv[1], sys.argv[2])" \
    "$tmp" "$dest/$run/model_$large_iter.pt"
  rm -f "$tmp"
done
if [[ -n $sizes_dir ]]; then
  for run in "$sizes_dir"/*/; do
    bash "$(dirname "$0")/restore_run.sh" "${run%/}" "$dest/$(basename "$run")" >/dev/null
  done
fi
du -sh "$dest"/*
