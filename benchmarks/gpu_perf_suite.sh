#!/usr/bin/env bash
# One GPU call that runs every performance check of docs/benchmarks.md, in order, and writes each result
# (JSON + log) under $OUT. Each step has its own time limit so that one failure does not cost the rest.
#
#   bash benchmarks/gpu_perf_suite.sh            # after the kit's setup, with PYTHONPATH=/tmp/site:$PWD
#
# Steps: graph equivalence (deterministic, then with randomization and resets), env throughput with and
# without the env CUDA graph, device time per env-step phase, PPO update time (sparse and dense rollout
# dispatch, captured, bf16, eager sparse training dispatch; a kernel profile of the update; a probe of sparse
# expert heads through torch._grouped_mm), end-to-end training
# throughput. Reads SUITE_SKIP (space-separated step names) to leave steps out. The JSON and logs end up in
# one tarball, $OUT/suite.tgz (the device returns a limited number of files).
set -uo pipefail
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/gpu.txt"

step() {  # step NAME LIMIT_S CMD...
  local name=$1 limit=$2
  shift 2
  if [[ " ${SUITE_SKIP:-} " == *" $name "* ]]; then echo "== $name: skipped"; return; fi
  echo "== $name ($(date +%T), limit ${limit}s): $*"
  local t0=$SECONDS
  timeout "$limit" "$@" >"$OUT/$name.log" 2>&1
  local rc=$?
  echo "== $name: rc $rc in $((SECONDS - t0)) s"
  tail -n 25 "$OUT/$name.log"
}

step equiv_norandom 150 python benchmarks/graph_equivalence.py --num-envs 512 --steps 20 --no-random \
  --action-std 0.0 --out "$OUT/equiv_norandom.json"
mkdir -p /tmp/suite && cp "$OUT"/equiv_*.json /tmp/suite/ 2>/dev/null
step equiv_random 120 python benchmarks/graph_equivalence.py --num-envs 512 --steps 30 --out "$OUT/equiv_random.json"
# the captured PPO update (with and without captured gathers) against the eager one, MoE and MLP, small sizes
step gpu_tests 240 python -m pytest -q -p no:cacheprovider tests/test_gpu_capture.py
# the captured env step with and without the kinematics reuse, bit for bit; the closed-form contacts against MuJoCo's
step gpu_env_tests 180 python -m pytest -q -p no:cacheprovider tests/test_kinematics_reuse.py \
  tests/test_sphere_terrain.py -k gpu
step env_graph 150 python -m faultloco.cli.bench --task go2_rough --num-envs 4096 16384 --steps 100 --warmup 20 \
  --out "$OUT/env_graph.json" env.cuda_graph=true
# the first physics step computing its own kinematics again (sim.reuse_kinematics=false): compare with env_graph
step env_graph_noreuse 150 python -m faultloco.cli.bench --task go2_rough --num-envs 16384 --steps 100 --warmup 20 \
  --out "$OUT/env_graph_noreuse.json" env.cuda_graph=true sim.reuse_kinematics=false
step env_graph_compiled 240 python -m faultloco.cli.bench --task go2_rough --num-envs 16384 --steps 100 --warmup 20 \
  --out "$OUT/env_graph_compiled.json" env.cuda_graph=true env.compile_rewards=true  # fused reward terms
# the Newton loop of a captured step waits for the slowest world: other caps (results/scripts/probe_solver.py,
# docs/benchmarks.md "Fourteenth session") against env_graph's shipped 6, bare physics and env step alike: 10
# (shipped until the twentieth session) and 4
for it in 10 4; do
  step "env_graph_iter$it" 120 python -m faultloco.cli.bench --task go2_rough --num-envs 16384 --steps 100 \
    --warmup 20 --out "$OUT/env_graph_iter$it.json" env.cuda_graph=true "sim.solver_iterations=$it"
done
# the same surface in one heightfield per block of K x K tiles (terrain.hfield_block_tiles): fewer sphere pairs
# for the heightfield kernel, more for the broadphase (docs/benchmarks.md "Twenty-first session")
for k in 1 3; do
  step "env_graph_blocks$k" 240 python -m faultloco.cli.bench --task go2_rough --num-envs 16384 --steps 100 \
    --warmup 20 --out "$OUT/env_graph_blocks$k.json" env.cuda_graph=true "terrain.hfield_block_tiles=$k"
done
step env_eager 150 python -m faultloco.cli.bench --task go2_rough --num-envs 4096 16384 --steps 100 --warmup 20 \
  --out "$OUT/env_eager.json" env.cuda_graph=false
for n in 4096 16384; do  # device time per phase of the eager step (what each phase costs once captured)
  step "profile_$n" 120 python benchmarks/profile_step.py --num-envs "$n" --steps 20 --out "$OUT/profile_$n.json"
done
# the same with one heightfield per block of 3 x 3 tiles: did the heightfield kernel's time fall with its pairs,
# and the broadphase's rise? (docs/benchmarks.md "Twenty-second session": the bare physics did not move)
step profile_16384_blocks3 120 python benchmarks/profile_step.py --num-envs 16384 --steps 20 --top 25 \
  --out "$OUT/profile_16384_blocks3.json" terrain.hfield_block_tiles=3
step ppo_sparse 120 python -m faultloco.cli.bench --ppo --task go2_rough --agent moe_large mlp_large \
  --num-envs 16384 --steps 24 --out "$OUT/ppo_sparse.json"
# rollout act without the sparse dispatch's per-expert host syncs (all heads in two matmuls); compare with ppo_graph
step ppo_dense 90 python -m faultloco.cli.bench --ppo --task go2_rough --agent moe_large --num-envs 16384 \
  --steps 24 --out "$OUT/ppo_dense.json" algorithm.cuda_graph_update=true actor.inference_dispatch=dense \
  critic.inference_dispatch=dense
step ppo_graph 120 python -m faultloco.cli.bench --ppo --task go2_rough --agent moe_large mlp_large \
  --num-envs 16384 --steps 24 --out "$OUT/ppo_graph.json" algorithm.cuda_graph_update=true
# PCGrad over the fault conditions (the released MoE's setting), captured; and its two gradient paths, eager
step ppo_graph_pcgrad 120 python -m faultloco.cli.bench --ppo --task go2_rough --agent moe_large mlp_large \
  --num-envs 16384 --steps 24 --out "$OUT/ppo_graph_pcgrad.json" algorithm.cuda_graph_update=true algorithm.use_pcgrad=true
step pcgrad_paths 120 python benchmarks/pcgrad_paths.py --num-envs 16384 --device cuda --rounds 1 \
  --out "$OUT/pcgrad_paths.json"
step ppo_graph_grouped_mm 120 python -m faultloco.cli.bench --ppo --task go2_rough --agent moe_large \
  --num-envs 16384 --steps 24 --out "$OUT/ppo_graph_grouped_mm.json" algorithm.cuda_graph_update=true \
  actor.train_dispatch=grouped_mm actor.inference_dispatch=grouped_mm critic.train_dispatch=grouped_mm
step ppo_fp32 120 python -m faultloco.cli.bench --ppo --task go2_rough --agent moe_large mlp_large \
  --num-envs 16384 --steps 24 --out "$OUT/ppo_fp32.json" algorithm.cuda_graph_update=true algorithm.matmul_precision=highest
step ppo_bf16 120 python -m faultloco.cli.bench --ppo --task go2_rough --agent moe_large mlp_large \
  --num-envs 16384 --steps 24 --out "$OUT/ppo_bf16.json" algorithm.cuda_graph_update=true algorithm.use_mixed_precision=true
# the aux losses (velocity estimator, fault classifier) on an eighth of each mini-batch; compare with ppo_graph
step ppo_graph_auxfrac 90 python -m faultloco.cli.bench --ppo --task go2_rough --agent moe_large --num-envs 16384 \
  --steps 24 --out "$OUT/ppo_graph_auxfrac.json" algorithm.cuda_graph_update=true algorithm.aux_batch_fraction=0.125
step ppo_bf16_auxfrac 90 python -m faultloco.cli.bench --ppo --task go2_rough --agent moe_large --num-envs 16384 \
  --steps 24 --out "$OUT/ppo_bf16_auxfrac.json" algorithm.cuda_graph_update=true algorithm.use_mixed_precision=true \
  algorithm.aux_batch_fraction=0.125
# the bias gradients as one matmul each instead of autograd's column sum (faultloco/modules/bias_grad.py);
# compare with ppo_graph and ppo_bf16_auxfrac
step ppo_graph_matmulbias 90 python -m faultloco.cli.bench --ppo --task go2_rough --agent moe_large mlp_large \
  --num-envs 16384 --steps 24 --out "$OUT/ppo_graph_matmulbias.json" algorithm.cuda_graph_update=true \
  algorithm.matmul_bias_grad=true
step ppo_bf16_auxfrac_matmulbias 90 python -m faultloco.cli.bench --ppo --task go2_rough --agent moe_large \
  --num-envs 16384 --steps 24 --out "$OUT/ppo_bf16_auxfrac_matmulbias.json" algorithm.cuda_graph_update=true \
  algorithm.use_mixed_precision=true algorithm.aux_batch_fraction=0.125 algorithm.matmul_bias_grad=true
# the captured update without its mini-batch gathers in the graph (algorithm.capture_gathers=false; null, the
# shipped value, puts them in whenever cuda_graph_update is on): compare with ppo_graph (docs/benchmarks.md
# "Twenty-third session": 7 ms off both Large updates); and the fast preset as shipped, captured
step ppo_graph_nogathers 120 python -m faultloco.cli.bench --ppo --task go2_rough --agent moe_large mlp_large \
  --num-envs 16384 --steps 24 --out "$OUT/ppo_graph_nogathers.json" algorithm.cuda_graph_update=true \
  algorithm.capture_gathers=false
step ppo_fast 90 python -m faultloco.cli.bench --ppo --task go2_rough --agent moe_large_fast \
  --num-envs 16384 --steps 24 --out "$OUT/ppo_fast.json" algorithm.cuda_graph_update=true
step ppo_train_sparse 90 python -m faultloco.cli.bench --ppo --task go2_rough --agent moe_large --num-envs 16384 \
  --steps 24 --out "$OUT/ppo_train_sparse.json" actor.train_dispatch=sparse critic.train_dispatch=sparse
# kernel time of one eager update by op, kernel category and forward submodule (TF32, then bf16)
# sparse expert heads inside a capture: sort + torch._grouped_mm against the dense dispatch (issue 6)
step probe_grouped_mm 90 python benchmarks/probe_grouped_mm.py --out "$OUT/probe_grouped_mm.json"
# the std-table gather of the MoE's distribution: indexing against the one-hot sum (same call, same card)
step probe_expert_rows 60 python benchmarks/probe_expert_rows.py --out "$OUT/probe_expert_rows.json"
step profile_ppo 120 python benchmarks/profile_ppo.py --agent moe_large mlp_large --num-envs 16384 --steps 24 \
  --out "$OUT/profile_ppo.json"
step profile_ppo_bf16 120 python benchmarks/profile_ppo.py --agent moe_large --num-envs 16384 --steps 24 \
  --out "$OUT/profile_ppo_bf16.json" algorithm.use_mixed_precision=true
step profile_ppo_matmulbias 120 python benchmarks/profile_ppo.py --agent moe_large mlp_large --num-envs 16384 \
  --steps 24 --out "$OUT/profile_ppo_matmulbias.json" algorithm.matmul_bias_grad=true
step train_graph 150 python benchmarks/train_throughput.py --agent moe_large --num-envs 16384 --iterations 4 \
  --cuda-graph --out "$OUT/train_graph.json"
step train_graph_ppograph 150 python benchmarks/train_throughput.py --agent moe_large --num-envs 16384 \
  --iterations 4 --cuda-graph --out "$OUT/train_graph_ppograph.json" algorithm.cuda_graph_update=true
step train_eager 120 python benchmarks/train_throughput.py --agent moe_large --num-envs 16384 --iterations 3 \
  --out "$OUT/train_eager.json"
# contact/constraint buffer sizes: the same physics unless a world overflows (the bench's overflow check raises)
for cfg in "48 160" "48 128" "32 128"; do
  set -- $cfg
  step "sweep_ncon$1_njmax$2" 75 python -m faultloco.cli.bench --task go2_rough --num-envs 16384 --steps 100 \
    --warmup 20 --out "$OUT/sweep_ncon$1_njmax$2.json" env.cuda_graph=true "sim.nconmax=$1" "sim.njmax=$2" \
    sim.on_overflow=raise
done
cp "$OUT"/*.json /tmp/suite/ 2>/dev/null
# one tarball: the device returns only a limited number of files from $OUT
(cd "$OUT" && tar czf suite.tgz --exclude suite.tgz -- *.json *.log 2>/dev/null && rm -f -- *.json *.log)
echo "== suite done at $(date +%T): results in $OUT/suite.tgz"
