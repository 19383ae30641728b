#!/usr/bin/env bash
# Unpack a committed run (results/runs/<pair>/<run>: configs, run.json, xz-compressed checkpoint and
# tensorboard events) into a run directory that faultloco-train --resume and faultloco-play --run accept.
#
#   bash results/scripts/restore_run.sh results/runs/go2_rough_pair_seed42/<run> [DEST]   # prints DEST
set -euo pipefail
src=${1:?usage: restore_run.sh RUN [DEST]}
[[ -f $src/run.json ]] || { echo "restore_run.sh: $src has no run.json; is it a committed run?" >&2; exit 2; }
dest=${2:-logs/go2_rough/$(basename "$src")}
mkdir -p "$dest"
cp "$src"/run.json "$src"/resolved_*.yaml "$dest"/
for f in "$src"/*.xz; do xz -dc "$f" >"$dest/$(basename "${f%.xz}")"; done
echo "$dest"
