#!/usr/bin/env bash
# The GPU measurements the open work waits for, in one call that fits a time budget.
#
#   bash benchmarks/open_measurements.sh SECONDS
#
# Stages run in order of how little they cost for what they settle; a stage that no longer
# fits the seconds left is skipped and says so. Every stage writes its result file as soon
# as it has it (under $OUT, default benchmarks/results), so a call cut short keeps what
# finished. One log per stage beside the results.
#
# Environment:
#   OUT       where results and logs go (default benchmarks/results)
#   PY        the Python to run (default python3)
#   WHEELS    a folder of wheels to install first (into a private target folder) where the
#             machine lacks mujoco / mujoco-mjx / brax
#   BASELINE  an older tree of the project (a `git archive` of it); when set, its
#             train_throughput runs beside this tree's in the same call (single-device path
#             no slower than before)
#   TINY=1    a CPU rehearsal at tiny sizes (meaningless numbers)
#   STAGES    which stages, comma-separated, in the order below (default: the first six,
#             throughput_baseline ... learning_reweighted); also env_2e20, per_cost, per_parts, latency, startup, lstm_update, vs_brax,
#             learning_paper_a, learning_paper_b, learning_trees, learning_normalised, learning_residual,
#             learning_demos, learning_her, value_bias. CELLS_<stage> replaces a learner stage's cells. The learner stages
#             share what is left of SECONDS evenly (see below).
#   SECONDS_<stage>  this many seconds (at most what is left) for that learner stage instead
#             of its even share; the stages after it share the rest
#   SEEDS     seeds per cell of every learner stage but value_bias (default 5)
#   DEMO_FILE the citrus_dense demonstrations of learning_demos (default: the committed set
#             planned 2 cm clear of the obstacles)
#   ARCHIVE   a file that, after every stage, holds all of OUT as a .tar.gz (for a caller
#             that can take back only a few files)
set -uo pipefail
cd "$(dirname "$0")/.."
LIMIT=${1:?usage: open_measurements.sh SECONDS}
START=$(date +%s)
OUT=${OUT:-benchmarks/results}
PY=${PY:-python3}
TINY=${TINY:-0}
mkdir -p "$OUT"

if [ -n "${WHEELS:-}" ]; then
  SITE=$(mktemp -d)
  timeout $((LIMIT / 3)) "$PY" -m pip install --quiet --no-deps --target "$SITE" "$WHEELS"/*.whl \
    > "$OUT/install.log" 2>&1 || echo "wheel install failed: see $OUT/install.log"
  export PYTHONPATH="$SITE${PYTHONPATH:+:$PYTHONPATH}"
fi
export MJX_PICKER_COMPILE_CACHE_DIR=${MJX_PICKER_COMPILE_CACHE_DIR:-$(mktemp -d)}

left() { echo $((LIMIT - ($(date +%s) - START))); }

# stage NAME TIMEOUT MIN PYTHONPATH_PREFIX COMMAND...: runs COMMAND within TIMEOUT seconds, cut
# to the seconds left, unless that leaves it fewer than MIN seconds; the prefix (an older tree),
# then this tree, come first on PYTHONPATH.
stage() {
  local name=$1 limit=$2 need=$3 prefix=$4; shift 4
  local l; l=$(left)
  [ "$limit" -gt "$l" ] && limit=$l
  if [ "$limit" -lt "$need" ]; then echo "[$name] skipped: ${limit}s for it, needs ${need}s"; return; fi
  echo "[$name] start (${limit}s at most, ${l}s left)"
  local t0; t0=$(date +%s)
  PYTHONPATH="${prefix:+$prefix:}$PWD${PYTHONPATH:+:$PYTHONPATH}" timeout "$limit" "$@" > "$OUT/$name.log" 2>&1
  echo "[$name] rc=$? in $(( $(date +%s) - t0 ))s"; tail -n 15 "$OUT/$name.log"
  archive
}

# OUT as one .tar.gz at ARCHIVE, replaced whole (a call cut off mid-write keeps the last one).
# An ARCHIVE inside OUT leaves itself out.
archive() {
  [ -n "${ARCHIVE:-}" ] || return 0
  tar -czf "$ARCHIVE.part" --exclude="./$(basename "$ARCHIVE")" --exclude="./$(basename "$ARCHIVE").part" \
    -C "$OUT" . && mv "$ARCHIVE.part" "$ARCHIVE"
}

tiny() { [ "$TINY" = 1 ] && echo "$1"; }
STAGES=${STAGES:-throughput_baseline,throughput,mesh,env_hard_tiers,learning,learning_reweighted}
want() { [[ ",$STAGES," == *",$1,"* ]]; }

# Device and versions, once.
"$PY" -c "import mjx_picker.bench as b, json; print(json.dumps({'device': b.device_info(), 'versions': b.versions()}))" \
  > "$OUT/device.json" 2> "$OUT/device.log"; cat "$OUT/device.json"; archive

# 1. The single-device path against an older tree, same card, same call.
if [ -n "${BASELINE:-}" ] && want throughput_baseline; then
  stage throughput_baseline 90 60 "$BASELINE" "$PY" "$BASELINE/benchmarks/train_throughput.py" --algorithms sac \
    --chunks 3 $(tiny "--num-envs 64 --batch-size 64 --chunk-steps 640") --out "$OUT/baseline"
fi
want throughput && stage throughput 90 60 "" "$PY" benchmarks/train_throughput.py --algorithms sac --chunks 3 \
  $(tiny "--num-envs 64 --batch-size 64 --chunk-steps 640") --out "$OUT"
# 2. A one-device mesh against no mesh (at most 5 % dearer), after the pair above: with
#    little time left the pair, which needs both halves, goes first.
want mesh && stage mesh 130 80 "" "$PY" benchmarks/mesh_overhead.py --chunks 3 --repeats 1 $(tiny --tiny) --out "$OUT"
# 3. Env steps of the hard tiers beside today's trees at 2^16 environments.
if [ "$TINY" = 1 ]; then LOG2=8; else LOG2=16; fi
want env_hard_tiers && stage env_hard_tiers 150 60 "" "$PY" benchmarks/env_throughput.py \
  --envs citrus_a,citrus_dense,grid_ur10_dense,grid_ur10,citrus_dense@obs_rays=16 \
  --min-log2 $LOG2 --max-log2 $LOG2 --suffix _hard_tiers --out "$OUT"
# 4. Speed figures, where asked for: env steps at 2^20, PER-DDPG against DDPG per
#    update, single-query planning latency, brax's SAC against ours (before the learners,
#    which take what is left).
if [ "$TINY" = 1 ]; then BIG=8; else BIG=20; fi
# With citrus_a's profile at that size: kinematics alone, then with the clearance, beside the full step.
want env_2e20 && stage env_2e20 200 60 "" "$PY" benchmarks/env_throughput.py --envs citrus_a,citrus_c,grid_ur10 \
  --min-log2 $BIG --max-log2 $BIG --profile --suffix _2e20 --out "$OUT"
want per_cost && stage per_cost 150 60 "" "$PY" benchmarks/train_throughput.py --env grid_ur10 \
  --algorithms ddpg,per_ddpg --chunks 3 $(tiny "--num-envs 64 --batch-size 64 --chunk-steps 640") \
  --suffix _per_ddpg_grid_ur10 --out "$OUT"
# Where PER-DDPG's extra cost per update goes: our SumTree's sample and update alone at its
# preset's size (2^20 leaves, batch 16384), beside the round of both.
if [ "$TINY" = 1 ]; then PB="--batches 64 --iters 10"; else PB="--batches 16384"; fi
want per_parts && stage per_parts 120 40 "" "$PY" benchmarks/sumtree.py --min-log2 $BIG --max-log2 $BIG $PB \
  --parts --suffix _per_parts --out "$OUT"
want latency && stage latency 120 60 "" "$PY" benchmarks/planning_latency.py $(tiny "--queries 4 --repeats 1") \
  --out "$OUT"
# Start-up: train --quick with an empty compilation cache and a warm one, its own clock
# from the call of train() to the end of its first chunk, and the sampler's tracing.
want startup && stage startup 200 90 "" "$PY" benchmarks/trace_cost.py --envs citrus_a --programs sample_scene \
  --rounds 1 --out "$OUT"
# One Adam step of the LSTM over the LSTM-SAC preset's windows (1,024 of 16 steps) and the full
# LSTM-SAC update, with the scan's loop unrolled 1, 2, 4 and 16 steps (learner.lstm_unroll).
want lstm_update && stage lstm_update 150 60 "" "$PY" benchmarks/lstm_update.py --B 1024 --agent-batch 1024 \
  --unrolls 2,4,16 $(tiny "--B 16 --agent-batch 8 --inner 2 --repeats 1") --out "$OUT"
want vs_brax && stage vs_brax 240 120 "" "$PY" benchmarks/vs_brax.py \
  $(tiny "--num-envs 16 --batch-size 32 --steps 2048 --evals 2 --eval-episodes 8") --out "$OUT"
# 5-8. The learner stages, in the order of LEARNERS, share what is left: each takes an even
#    part of it among the wanted ones still to come (benchmarks/learning.py starts no cell
#    that the longest before it says would not fit, so no margin is held back for that).
LEARNERS=(learning_paper_a learning_paper_b learning_trees learning_normalised learning_residual learning
          learning_reweighted learning_demos learning_her value_bias)
share() {  # share NAME: the seconds left over the wanted learner stages from NAME on
  local n=0 on=0 s
  for s in "${LEARNERS[@]}"; do
    [ "$s" = "$1" ] && on=1
    [ "$on" = 1 ] && want "$s" && n=$((n + 1))
  done
  echo $(( $(left) / (n > 0 ? n : 1) ))
}
# learn NAME SEEDS OUT_DIR ARGS...: benchmarks/learning.py on its share, 200 queries an env;
# CELLS_<NAME> (e.g. CELLS_learning_paper_a=lstm_ddpg:citrus_a:paper), where set, replaces the
# stage's cells (a later call measures what an earlier one did not reach).
learn() {
  local name=$1 seeds=$2 dir=$3; shift 3
  want "$name" || return 0
  local t; t=$(share "$name")
  local secs="SECONDS_$name"
  [ -n "${!secs:-}" ] && t=$(( ${!secs} < $(left) ? ${!secs} : $(left) ))
  local var="CELLS_$name" cells=()
  [ -n "${!var:-}" ] && cells=(--cells "${!var}")
  stage "$name" "$t" 150 "" "$PY" benchmarks/learning.py --seeds "$seeds" --queries 200 \
    --time-budget $(( t - 20 )) $(tiny --tiny) --out "$dir" "$@" "${cells[@]}"
}
# 5. The papers' learners in paper mode at the presets (the GPU recipe), SEEDS seeds a cell
#    trained together: paper A's on tree A, then paper B's on the power grid, beside the APF
#    prior alone.
SEEDS=${SEEDS:-5}
learn learning_paper_a "$SEEDS" "$OUT/paper_a" \
  --cells sac:citrus_a:paper,lstm_sac:citrus_a:paper,ddpg:citrus_a:paper,lstm_ddpg:citrus_a:paper
learn learning_paper_b "$SEEDS" "$OUT/paper_b" --cells per_ddpg:grid_ur10:paper,ddpg:grid_ur10:paper,dqn:grid_ur10:paper
# LSTM-SAC on paper A's other trees in paper mode, then paper A's learners in residual mode on
# tree A (our extension, beside the prior alone), SEEDS seeds a cell.
learn learning_trees "$SEEDS" "$OUT/paper_a_trees" --cells lstm_sac:citrus_b:paper,lstm_sac:citrus_c:paper
# SAC in paper mode on the three trees at LSTM-SAC's paper-mode preset sizes and settings
# (4,096 envs, batches of 2,048, 6.6M env steps, a layer-normalised critic and normalised
# observations; SAC keeps its 32 replayed transitions an env step, so 64 updates an iteration
# against the LSTM's 4 updates of 2,048 windows), then LSTM-SAC at its preset: the LSTM
# against the MLP at equal envs, batch rows and env steps.
SAME='num_envs=4096;batch_size=2048;total_steps=6553600;eval_interval=327680'
SAME="$SAME;learner.critic_layer_norm=true;learner.normalize_observations=true"
learn learning_normalised "$SEEDS" "$OUT/normalised" \
  --cells "sac:citrus_c:paper:$SAME,sac:citrus_a:paper:$SAME,sac:citrus_b:paper:$SAME,lstm_sac:citrus_c:paper,lstm_sac:citrus_a:paper,lstm_sac:citrus_b:paper"
learn learning_residual "$SEEDS" "$OUT/residual" \
  --cells sac:citrus_a:residual,lstm_sac:citrus_a:residual,ddpg:citrus_a:residual,lstm_ddpg:citrus_a:residual
# 6. Learners on the hard tier in both modes, on the committed certified queries; then SAC in
#    paper mode with the repulsion at a fifth (the replayed returns of benchmarks/horizon.py
#    rank the way into the pocket above standing still only then).
learn learning "$SEEDS" "$OUT" --cells sac:citrus_dense:paper,sac:citrus_dense:residual,lstm_sac:citrus_dense:paper
learn learning_reweighted "$SEEDS" "$OUT/reweighted" --cells sac:citrus_dense:paper \
  --set 'env_overrides={"reward": {"repulsion_scale": 0.2}}'
# 6b. The hard tier with demonstrations: a quarter of the training envs follow the shortcut
#     RRT-Connect paths of the committed training scenes (seed 1, never the evaluation
#     queries' seed 0), planned 2 cm clear of every obstacle (the set at no clearance, whose
#     paths graze the obstacles, is the one LSTM-SAC in paper mode was measured with: DEMO_FILE
#     names it), the repulsion at a fifth; LSTM-SAC and SAC in paper mode, then LSTM-SAC
#     and SAC in residual mode; then paper B's DDPG and PER-DDPG on grid_ur10_dense with its set.
DEMO_FILE=${DEMO_FILE:-benchmarks/results/certified/citrus_dense_demos_clear20mm_seed1_512.npz}
DEMO="demonstrations=$DEMO_FILE;demo_fraction=0.25"
DEMO="$DEMO;env_overrides.reward.repulsion_scale=0.2;keep_best=true"
GRID="demonstrations=benchmarks/results/certified/grid_ur10_dense_demos_seed1_512.npz;demo_fraction=0.25;keep_best=true"
learn learning_demos "$SEEDS" "$OUT/demos" --cells \
  "lstm_sac:citrus_dense:paper:$DEMO,sac:citrus_dense:paper:$DEMO,lstm_sac:citrus_dense:residual:$DEMO,sac:citrus_dense:residual:$DEMO,ddpg:grid_ur10_dense:paper:$GRID,per_ddpg:grid_ur10_dense:paper:$GRID"
# 7. Hindsight goals (her_ratio), where asked for: SAC in paper mode with half its windows
#    relabelled, on the hard tier and on tree A (their plain rows: stage learning, and the
#    README's GPU table).
learn learning_her "$SEEDS" "$OUT/her" --cells sac:citrus_dense:paper:her_ratio=0.5,sac:citrus_a:paper:her_ratio=0.5
# 8. DDPG's critic bias at the GPU recipe, where asked for: plain, with TD3's twin critics and
#    target smoothing, and with hindsight goals on top (benchmarks/value_bias.py; the CPU-sized
#    table is in the README).
want value_bias && stage value_bias "$(share value_bias)" 150 "" "$PY" benchmarks/value_bias.py --seeds 2 --queries 200 \
  --cells "ddpg:grid_ur10:paper,ddpg:grid_ur10:paper:learner.twin_critics=true;learner.target_noise=0.2,ddpg:grid_ur10:paper:her_ratio=0.5;learner.twin_critics=true;learner.target_noise=0.2" \
  $(tiny --tiny) --out "$OUT/value_bias"
echo "done in $(( $(date +%s) - START ))s"
