#!/usr/bin/env bash
# Train MoE Large and MLP Large side by side on one GPU with the same budget (wall clock, envs, seed), then
# pack each run directory it trained (configs, run.json, xz-compressed events and latest checkpoint) into
# $OUT/run_<run name>.tar.
#
#   MINUTES=8 NUM_ENVS=8192 bash results/scripts/train_pair.sh                 # new runs
#   MINUTES=8 RESUME="/tmp/runs/go2_rough/A /tmp/runs/go2_rough/B" bash results/scripts/train_pair.sh   # continue them
#   SOLO=1 MINUTES=5 NUM_ENVS=16384 bash results/scripts/train_pair.sh         # one after the other, each alone
#   TASK=go2_rough_release SOLO=1 ... bash results/scripts/train_pair.sh      # new runs on another task (default go2_rough)
#   SOLO=1 MINUTES=4 RESUME="A B" bash results/scripts/train_pair.sh           # continue them one at a time, B up to A's count
#   SEED=7 RUN_NAME=seed7 AGENTS=moe_large ... bash results/scripts/train_pair.sh   # new runs with another seed and name
#   MOE_OVERRIDES="agent.actor.routing=scheduled ..." ...                       # extra overrides for the MoE runs only
#                                                                              # (MLP_OVERRIDES likewise for the MLP runs)
#
# By default both processes share the GPU for the whole budget, so each gets about half of it: the comparison
# is at equal wall clock and (nearly) equal env steps. With SOLO=1 the agents train one after the other, each
# on the whole GPU: the first for MINUTES, the next ones up to the first one's iteration count (equal env
# steps; MINUTES still caps each), so their wall-clock times to walk are not halved by a neighbour. (Sharing
# a card cost about 8 % of the summed solo rates in the third session.) GRAPH=true|false sets the env's CUDA-graph capture
# (default: true only if both /tmp/suite/equiv_{norandom,random}.json, written by gpu_perf_suite.sh, find the
# captured step as close to the eager one as a second eager run is); PPO_GRAPH=true|false likewise sets the
# captured PPO update (default: true only if /tmp/suite/ppo_graph.json's losses match /tmp/suite/ppo_sparse.json's).
set -uo pipefail
OUT=${OUT:-/tmp/out}
MINUTES=${MINUTES:-8}
NUM_ENVS=${NUM_ENVS:-8192}
AGENTS=${AGENTS:-"moe_large mlp_large"}
TASK=${TASK:-go2_rough}  # new runs only: a resumed run keeps its own task
MAX_ITERATIONS=${MAX_ITERATIONS:-20000}
RUNS=${RUNS_DIR:-/tmp/runs}
RUN_NAME=${RUN_NAME:-pair}  # new runs: <time>_<agent>_<RUN_NAME>
seed_args=()
[[ -n ${SEED:-} ]] && seed_args=(--seed "$SEED")  # new runs only (default: faultloco-train's 42)
mkdir -p "$OUT" "$RUNS"
if [[ -z ${GRAPH:-} ]]; then
  GRAPH=$(python - <<'EOF'
import json, pathlib
checks = [pathlib.Path(f"/tmp/suite/equiv_{m}.json") for m in ("norandom", "random")]
ok = all(p.exists() and json.loads(p.read_text()).get("equivalent") for p in checks)  # verdict vs the eager control
print("true" if ok else "false")
EOF
)
fi
if [[ -z ${PPO_GRAPH:-} ]]; then  # the captured PPO update only if its losses matched the eager update's
  PPO_GRAPH=$(python - <<'EOF'
import json, pathlib
a, b = pathlib.Path("/tmp/suite/ppo_sparse.json"), pathlib.Path("/tmp/suite/ppo_graph.json")
ok = False
if a.exists() and b.exists():
    ra, rb = json.loads(a.read_text())["results"], json.loads(b.read_text())["results"]
    ok = len(ra) == len(rb) and all(
        abs(x["loss"][k] - y["loss"][k]) <= 1e-3 * max(1.0, abs(x["loss"][k]))
        for x, y in zip(ra, rb) for k in ("value", "surrogate", "entropy"))
print("true" if ok else "false")
EOF
)
fi
echo "env.cuda_graph=$GRAPH algorithm.cuda_graph_update=$PPO_GRAPH minutes=$MINUTES moe: ${MOE_OVERRIDES:-} mlp: ${MLP_OVERRIDES:-}"
overrides_for() {  # the extra overrides of an agent or run name: MOE_OVERRIDES for moe_*, MLP_OVERRIDES for mlp_*
  case "$1" in
    *moe_*) echo "${MOE_OVERRIDES:-}" ;;
    *mlp_*) echo "${MLP_OVERRIDES:-}" ;;
  esac
}
latest_iteration() {  # the highest K of the model_K.pt files of the given run directories
  ls "$@" 2>/dev/null | sed -n 's/^model_\([0-9]*\)\.pt$/\1/p' | sort -n | tail -n 1
}
started=$(mktemp)  # runs with a checkpoint newer than this were trained by this call
pids=()
if [[ -n ${RESUME:-} ]]; then
  for run in $RESUME; do
    name=$(basename "$run")
    read -ra extra <<<"$(overrides_for "$name")"  # split into words without globbing ([a,b] lists stay literal)
    python -m faultloco.cli.train --resume "$run" --max-minutes "$MINUTES" --max-iterations "$MAX_ITERATIONS" \
      "task.env.cuda_graph=$GRAPH" "agent.algorithm.cuda_graph_update=$PPO_GRAPH" "${extra[@]}" \
      >"$OUT/train_$name.log" 2>&1 &
    pids+=($!)
    if [[ -n ${SOLO:-} ]]; then  # one at a time; the next ones up to this one's iteration count
      wait "$!"; echo "train $name: rc $?"; pids=()
      last=$(latest_iteration "$run")
      [[ -n $last ]] && MAX_ITERATIONS=$((last + 1))
      echo "next runs: --max-iterations $MAX_ITERATIONS"
    fi
  done
else
  for agent in $AGENTS; do
    read -ra extra <<<"$(overrides_for "$agent")"
    python -m faultloco.cli.train --task "$TASK" --agent "$agent" --num-envs "$NUM_ENVS" --max-iterations "$MAX_ITERATIONS" \
      --max-minutes "$MINUTES" --log-dir "$RUNS" --run-name "$RUN_NAME" "${seed_args[@]}" "task.env.cuda_graph=$GRAPH" \
      "agent.algorithm.cuda_graph_update=$PPO_GRAPH" "${extra[@]}" >"$OUT/train_$agent.log" 2>&1 &
    pids+=($!)
    if [[ -n ${SOLO:-} ]]; then  # wait for it, then give the next agent the same number of iterations
      wait "$!"; echo "train $agent: rc $?"; pids=()
      last=$(latest_iteration "$RUNS/$TASK"/*_"$agent"_"$RUN_NAME")
      [[ -n $last ]] && MAX_ITERATIONS=$((last + 1))
      echo "next agents: --max-iterations $MAX_ITERATIONS"
    fi
  done
fi
for pid in "${pids[@]}"; do wait "$pid"; echo "train pid $pid: rc $?"; done
for log in "$OUT"/train_*.log; do echo "== $log"; grep -v "^\s*$" "$log" | tail -n 6; done
# one tarball per run that this call trained (the machine returns only so many files, each under a size limit;
# three full runs in one tar did not come back), in the committed layout of results/runs/<pair>/<run>: configs
# and run.json as they are, the latest checkpoint and the tensorboard events xz-compressed (restore_run.sh
# unpacks such a directory)
for run in "$RUNS"/*/*/; do
  run=${run%/}
  [[ -n $(find "$run" -maxdepth 1 -name 'model_*.pt' -newer "$started") ]] || continue  # not trained by this call
  stage=$(mktemp -d)
  dest="$stage/$(basename "$run")"
  mkdir -p "$dest"
  find "$run" -maxdepth 1 -type f \( -name '*.yaml' -o -name '*.json' \) -exec cp {} "$dest"/ \;
  latest=$(find "$run" -maxdepth 1 -name 'model_*.pt' | sort -V | tail -n 1)
  for f in $latest "$run"/events.out.tfevents.*; do
    [[ -f $f ]] && xz -T0 -6 -c "$f" >"$dest/$(basename "$f").xz"
  done
  tar cf "$OUT/run_$(basename "$run").tar" -C "$stage" .
  tar tvf "$OUT/run_$(basename "$run").tar"
done
