#!/usr/bin/env bash
# The GPU runs behind the README's GPU numbers, on any machine with one GPU, a PHASE at a time
# (a phase fits a limited stretch of machine time; training continues from stretch to stretch
# through experiments/device/device_chunk.sh).
#
#   experiments/device/gpu_session.sh train SECONDS RECIPE[@ROBOT][:SEED]...  # side by side
#                                  # (`python -m ddhrl.cli.recipes list`; PACK: device_chunk.sh;
#                                  # @ROBOT: a Stroker recipe on that arm, device_chunk.sh's
#                                  # $ROBOT: scratchlinear@panda:1 trains into
#                                  # runs/scratchlinear_panda_s1, logs scratchlinear_panda_s1.log)
#   experiments/device/gpu_session.sh eval CKPT...        # deployments: sync, no sync, 1,024 UNIPEN
#   experiments/device/gpu_session.sh figures CKPT...     # experiments/paper/figures.py
#   experiments/device/gpu_session.sh throughput CKPT...  # 1,024 UNIPEN digits at each physics
#                                  # setting of $SUBSTEPS (and refined by $REFINE steps)
#   experiments/device/gpu_session.sh rollout CKPT...     # the same batch timed over $REPEATS
#                                  # repeats at each setting of $SUBSTEPS and without physics
#   experiments/device/gpu_session.sh bench               # SAC vs Brax, MJX vs native MuJoCo
#   experiments/device/gpu_session.sh profile RECIPE...   # each recipe's whole process timed,
#                                  # its phases (time/* metrics), a trace of its second chunk
#                                  # summarised (experiments.bench.profile); $STEPS shortens it
#
# CKPT: pretrained (the shipped pair) or a recipe's run under runs/ (e.g. ego, s5m, or ego_pair:
# the ego Commander with the s5m Stroker); CKPT@ROBOT (eval, figures, throughput, rollout)
# deploys the pair's Stroker of that arm (--robot: pretrained@panda), its outputs under
# runs/CKPT_ROBOT/ and named so in $OUT. Everything worth keeping goes under $OUT.
# Environment:
#   OUT           the output folder (required);
#   DDHRL_DATA    the data root (default shared/data/ of this checkout: Quick, Draw!'s
#                 quickdraw/quickdraw_345cat_stroke3.npz and eval/*.npz);
#   TIME_LIMIT    seconds each command may run (`timeout`; default: no limit);
#   PART_SIZE     bundle $OUT into one tarball in parts of this size (`split -b`, e.g. 15M) after
#                 `train`, for a machine that returns few files of limited size; device_chunk.sh
#                 packs each run in parts of the same size (default: no bundle);
#   SUBSTEPS      physics settings, e.g. "100 40:0.005:implicitfast:fixed"; REFINE refinement
#                 steps, e.g. "300"; REPEATS timed runs (rollout); ONLY figure numbers and
#                 LIMIT targets each (figures).
# Packages: JAX, Flax, Optax, Orbax, mujoco, mujoco-mjx, brax (and jaxopt), trimesh,
# tensorboardX, imageio.
set -uo pipefail
phase=${1:?usage: gpu_session.sh train SECONDS RECIPE... | eval | figures | throughput | rollout | bench}
out=${OUT:?gpu_session.sh: OUT must name the output folder}
export DDHRL_DATA=${DDHRL_DATA:-$PWD/shared/data}
qd=data:quickdraw/quickdraw_345cat_stroke3.npz
export XLA_PYTHON_CLIENT_PREALLOCATE=false
export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-/tmp/jaxcache}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader

# A command under $TIME_LIMIT, if set.
limited() {
  if [ -n "${TIME_LIMIT:-}" ]; then timeout "$TIME_LIMIT" "$@"; else "$@"; fi
}

# The rollout's throughput: 1,024 targets in one batch, at each of $SUBSTEPS physics settings
# (each N, N physics steps a stroke at the scene's 2 ms, or N:TIMESTEP:INTEGRATOR[:LOOP], e.g.
# 40:0.005:implicitfast or 40:0.005:implicitfast:fixed, LOOP the --solver-loop; default: the
# Stroker's 100) into DIR/unipen_digits_1024[_<setting>];
# then with the plan refined by each of $REFINE gradient steps (default none) at the Stroker's
# physics, into DIR/unipen_digits_1024_refine<steps>; ROBOT (optional): the pair's Stroker of
# that arm.
throughput() {  # CKPT DIR [ROBOT]
  local ckpt=$1 dir=$2 setting s dt integrator loop suffix physics robot=()
  [ -z "${3:-}" ] || robot=(--robot "$3")
  for setting in ${SUBSTEPS:-100}; do
    IFS=: read -r s dt integrator loop <<<"$setting"
    physics=(--substeps "$s" ${dt:+--timestep "$dt"} ${integrator:+--integrator "$integrator"}
      ${loop:+--solver-loop "$loop"})
    suffix=$([ "$setting" = 100 ] || echo "_${setting//:/_}")
    limited python3 -m ddhrl.cli.eval --ckpt "$ckpt" "${robot[@]}" \
      --targets data:eval/unipen_digits.npz --limit 1024 --batch 1024 "${physics[@]}" \
      --out "$dir/unipen_digits_1024$suffix" 2>&1 | tail -n 1
  done
  for s in ${REFINE:-}; do
    limited python3 -m ddhrl.cli.eval --ckpt "$ckpt" "${robot[@]}" \
      --targets data:eval/unipen_digits.npz --limit 1024 --batch 1024 --refine "$s" \
      --out "$dir/unipen_digits_1024_refine$s" 2>&1 | tail -n 1
  done
}

case $phase in
train)
  seconds=${2:?usage: gpu_session.sh train SECONDS RECIPE[@ROBOT][:SEED]...}
  shift 2
  # Side by side on one GPU: each alone would leave it mostly idle (small batches).
  for job in "$@"; do
    name=${job%%:*} seed=$([ "$job" = "${job%%:*}" ] || echo "${job#*:}")
    recipe=${name%%@*} robot=$([ "$name" = "$recipe" ] || echo "${name#*@}")
    log=$recipe${robot:+_$robot}${seed:+_s$seed}
    ROBOT=$robot experiments/device/device_chunk.sh "$recipe" "$seconds" $seed \
      >"$out/$log.log" 2>&1 &
  done
  wait
  tail -n 3 "$out"/*.log
  if [ -n "${PART_SIZE:-}" ]; then  # the logs and every run's parts as one tarball
    (cd "$out" && tar -c --remove-files -- * | split -b "$PART_SIZE" - /tmp/train.tar.) &&
      mv /tmp/train.tar.?? "$out"/ && ls -l "$out"
  fi
  ;;
rollout)  # experiments.bench.rollout: one process, one compile a setting, REPEATS timed runs
  shift
  settings=()
  for setting in ${SUBSTEPS:-100} kinematic; do settings+=(--setting "$setting"); done
  mkdir -p "$out/rollout"
  for job in "$@"; do
    ckpt=${job%%@*} robot=$([ "$job" = "${job%%@*}" ] || echo "${job#*@}")
    [ "$ckpt" = pretrained ] || ckpt=runs/$ckpt
    limited python3 -m experiments.bench.rollout --ckpt "$ckpt" ${robot:+--robot "$robot"} \
      --targets data:eval/unipen_digits.npz --limit 1024 --repeats "${REPEATS:-5}" \
      "${settings[@]}" --out "$out/rollout/${ckpt##*/}${robot:+_$robot}.json" 2>&1 | tail -n 8
  done
  ;;
eval | figures | throughput)
  shift
  for parts in runs/*/*.tar.gz.aa; do  # a new machine: unpack the carried runs
    [ -f "$parts" ] || continue
    run=${parts%/*} name=${parts##*/}
    [ -d "$run/${name%%.*}" ] || cat "${parts%aa}"?? | tar -xz -C "$run"
  done
  mkdir -p runs/ego_pair "$out/$phase"
  ln -sfn ../ego/commander runs/ego_pair/commander  # the ego Commander with the s5m Stroker
  ln -sfn ../s5m/stroker runs/ego_pair/stroker
  for job in "$@"; do
    ckpt=${job%%@*} robot=$([ "$job" = "${job%%@*}" ] || echo "${job#*@}")
    robot_args=()
    [ -z "$robot" ] || robot_args=(--robot "$robot")
    [ "$ckpt" = pretrained ] || ckpt=runs/$ckpt
    work=runs/${ckpt##*/}${robot:+_$robot}  # outputs; for the shipped pair runs/pretrained
    if [ "$phase" = throughput ]; then
      mkdir -p "$work/throughput"
      throughput "$ckpt" "$work/throughput" "$robot"
      tar -czf "$out/throughput/${work##*/}.tar.gz" --exclude='*/targets/*' \
        --exclude='target_*.png' -C "$work" throughput
    elif [ "$phase" = eval ]; then
      mkdir -p "$work/eval"
      # Batch 256 like the figures' evaluations: one compiled rollout serves both phases
      # (the condition and sync are its arguments; the compilation cache is shared).
      limited python3 -m ddhrl.cli.eval --ckpt "$ckpt" "${robot_args[@]}" --targets "$qd:test" \
        --batch 256 --out "$work/eval/quickdraw_test" 2>&1 | tail -n 3
      SUBSTEPS=100 throughput "$ckpt" "$work/eval" "$robot"
      limited python3 -m ddhrl.cli.eval --ckpt "$ckpt" "${robot_args[@]}" --targets "$qd:test" \
        --batch 256 --no-sync --out "$work/eval/quickdraw_test_nosync" 2>&1 | tail -n 3
      if [ "$ckpt" != pretrained ] && [ -z "$robot" ]; then  # the export holds stroker/ alone
        limited python3 -m ddhrl.cli.policy export "$ckpt" "$work/export" 2>&1 | tail -n 1
      fi
      tar -czf "$out/eval/${work##*/}.tar.gz" --exclude='*/targets/*' -C "$work" eval \
        $([ -d "$work/export" ] && echo export)
    else
      only=${ONLY:-4,5,8,9}
      [ "$ckpt" = pretrained ] && only=${ONLY:-8,9}  # the shipped models have no training logs
      limited python3 -m experiments.paper.figures --ckpt "$ckpt" "${robot_args[@]}" \
        --out "$work/figures" --only "$only" --limit "${LIMIT:-512}" 2>&1 | tail -n 5
      tar -czf "$out/figures/${work##*/}.tar.gz" --exclude='*/targets/*' -C "$work" figures
    fi
  done
  ;;
bench)
  limited python3 -m experiments.bench.sac --num-timesteps 200000 --device-label "1x $(nvidia-smi \
    --query-gpu=name --format=csv,noheader | head -n1)" --out "$out/bench_sac_gpu.json" 2>&1 | tail -n 12
  limited python3 -m experiments.bench.mjx --envs 4096,16384 --substeps 100 --no-variants \
    --compile-cache /tmp/jaxcache --out "$out/bench_mjx_gpu.json" 2>&1 | tail -n 20
  ;;
profile)  # each recipe as one whole process: its seconds, its phases' (time/*), a trace summary
  shift
  for recipe in "$@"; do
    dir=$out/profile/$recipe
    mkdir -p "$dir"
    rm -rf "runs/profile_$recipe"
    start=$EPOCHREALTIME
    limited python3 -m ddhrl.cli.recipes train "$recipe" --out "runs/profile_$recipe" \
      --trace "$dir/trace" ${STEPS:+--steps "$STEPS"} >"$dir/train.log" 2>&1
    python3 -c 'import json, sys; r, steps, rc, t0, t1 = sys.argv[1:]; print(json.dumps({
      "recipe": r, "steps": steps, "exit": int(rc), "process_s": float(t1) - float(t0)}))' \
      "$recipe" "${STEPS:-recipe}" "$?" "$start" "$EPOCHREALTIME" >"$dir/process.json"
    tail -n 2 "$dir/train.log"
    cat "$dir/process.json"
    cp runs/"profile_$recipe"/*/metrics.jsonl "$dir/" 2>/dev/null
    python3 -m experiments.bench.profile "$dir/trace" --top 15 --out "$dir/summary.json" | head -n 12
    # The summary stays; the raw trace only where small enough to come back.
    find "$dir/trace" -name '*.xplane.pb' -delete
    find "$dir/trace" -name '*.trace.json.gz' -size +30M -delete
  done
  # Every recipe's phases in one table (the traced chunk runs slower: the profiler's cost).
  logs=()
  for recipe in "$@"; do logs+=(--log "$recipe=$out/profile/$recipe/train.log"); done
  python3 -m experiments.bench.phases "${logs[@]}" --out "$out/profile/phases.json" \
    --device "$(nvidia-smi --query-gpu=name --format=csv,noheader | head -n 1)" \
    --what "gpu_session.sh profile ${STEPS:+with STEPS=$STEPS}, each recipe alone"
  ;;
*) echo "gpu_session.sh: unknown phase $phase" >&2; exit 2 ;;
esac
