#!/usr/bin/env bash
# Stage the Fig. 5 runs at iteration 186 as evaluable run directories in DEST (default .fig5, which
# .git/info/exclude should ignore; carry it to the GPU machine and point eval_sizes.sh at it):
# - Large pair: the fourth session's checkpoints from git history (commit 7b5e079), made policy-only;
# - Medium / Small pairs: the committed policy-only runs of results/runs/go2_rough_sizes_seed42/.
#
#   bash results/scripts/stage_sizes.sh [DEST]      # run in the repository root, with the venv active
set -euo pipefail
dest=${1:-.fig5}
large_rev=7b5e079
large_dir=results/runs/2026-12-13_h200_solo4
mkdir -p "$dest"
for run in 2026-12-13_23-52-06_moe_large_pair 2026-12-13_23-55-47_mlp_large_pair; do
  mkdir -p "$dest/$run"
  for f in run.json resolved_agent.yaml resolved_task.yaml; do git show "$large_rev:$large_dir/$run/$f" >"$dest/$run/$f"; done
  tmp=$(mktemp)
  git show "$large_rev:$large_dir/$run/model_186.pt.xz" | xz -dc >"$tmp"
  python -c "import sys; from faultloco.runners import policy_only_checkpoint as w; w(sys.argv[1], sys.argv[2])" \
    "$tmp" "$dest/$run/model_186.pt"
  rm -f "$tmp"
done
for run in results/runs/go2_rough_sizes_seed42/*/; do
  bash "$(dirname "$0")/restore_run.sh" "${run%/}" "$dest/$(basename "$run")" >/dev/null
done
du -sh "$dest"/*
