#!/usr/bin/env bash
# The GPU runs behind the README's GPU numbers, one PHASE per `device` call (a call lasts at
# most 10 minutes; runs continue from call to call through experiments/device_chunk.sh).
#
#   experiments/gpu_session.sh train SECONDS JOB...  # side by side: paper, ego, stroker, s5m,
#                                                    # decay, box12, kin, lr3, kinlr3, tiny1d,
#                                                    # tiny3d, tiny4d, tinyp1, tinyp2,
#                                                    # tinypb1
#   experiments/gpu_session.sh eval CKPT...     # physics drift, deployments (sync, no sync,
#                                               # 1,024 UNIPEN)
#   experiments/gpu_session.sh figures CKPT...  # experiments/figures.py
#   experiments/gpu_session.sh throughput CKPT...  # 1,024 UNIPEN digits at each of $SUBSTEPS
#   experiments/gpu_session.sh bench         # SAC vs Brax, MJX vs native MuJoCo
#
# Environment: figures take ONLY (figure numbers), LIMIT (targets each) and FIG_S (its time
# limit, s); throughput takes SUBSTEPS (e.g. "100 50") and TP_S (each evaluation's limit).
# CKPT: pretrained (the shipped pair) or a run under runs/ (device, ego_pair).
# paper: the Commander's paper preset (runs/device/commander); ego: the ego-encoder Commander
# with the L2 reward (runs/ego/commander); stroker: the paper Stroker, with the kinematic
# observation features (runs/s6f/stroker); s5m: the shipped Stroker's run, joint angles only
# (runs/s5m/stroker; the earlier 512-arm one is runs/device/stroker). For issue 5's p99: decay,
# the paper Stroker with its learning rates decayed linearly to 10% (runs/decay/stroker), and
# box12, the same at a 0.12 rad action box (runs/box12/stroker), where the analytic IK Stroker
# misses 0.125% of goals by more than half a pixel against 1.35% at 0.1 rad (box12 ran on
# 2026-12-17: better tip errors, earlier protective stops; README).
# Expects the Quick, Draw! file and the eval sets under shared/data/ (copied from
# ../shared/data, which does not travel) and writes everything worth keeping under $OUT
# (at most 8 files come back: runs are packed into 15 MB tarball parts).
set -uo pipefail
phase=${1:?usage: gpu_session.sh train SECONDS | eval | bench}
out=${OUT:?gpu_session.sh: OUT must name the output folder}
qd=shared/data/quickdraw_345cat_stroke3.npz
data=(--data "$qd:train" --eval-data "$qd:test")
export XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader

export JAX_COMPILATION_CACHE_DIR=/tmp/jaxcache

paper() { experiments/device_chunk.sh commander "$1" "${data[@]}" --set keep=1; }
ego() {
  RUN=runs/ego experiments/device_chunk.sh commander "$1" "${data[@]}" --reward l2 \
    --set sac.encoder=ego --set sac.reward_scale=50 --set sac.init_alpha=0.1 \
    --set env.pen_start=ink --set keep=1
}
stroker() {
  RUN=runs/s6f experiments/device_chunk.sh stroker "$1" --set save_replay=false --set keep=1
}
s5m() {
  RUN=runs/s5m experiments/device_chunk.sh stroker "$1" --set save_replay=false --set keep=1 \
    --set env.kinematic_features=false
}
decay() {
  RUN=runs/decay experiments/device_chunk.sh stroker "$1" --set save_replay=false --set keep=1 \
    --set sac.final_lr_fraction=0.1
}
box12() {
  RUN=runs/box12 experiments/device_chunk.sh stroker "$1" --set save_replay=false --set keep=1 \
    --set sac.final_lr_fraction=0.1 --set env.max_joint_delta=0.12
}
# The tail of box12's and the shipped Stroker's tip error is not the tilt drift alone: CPU
# Strokers of the tiny recipe (300k kinematic strokes) drift as far and keep a 3-5 mm p99
# (README). What differs from the paper preset: kinematic training (kin) and 1e-3 learning
# rates (lr3), each alone here, and both (kinlr3: the tiny recipe at the paper's size).
lr1e3=(--set sac.actor_lr=0.001 --set sac.critic_lr=0.001 --set sac.alpha_lr=0.001)
kin() {
  RUN=runs/kin experiments/device_chunk.sh stroker "$1" --mode kinematic --set save_replay=false \
    --set keep=1
}
lr3() {
  RUN=runs/lr3 experiments/device_chunk.sh stroker "$1" --set save_replay=false --set keep=1 \
    "${lr1e3[@]}"
}
kinlr3() {
  RUN=runs/kinlr3 experiments/device_chunk.sh stroker "$1" --mode kinematic \
    --set save_replay=false --set keep=1 "${lr1e3[@]}"
}
# The tiny recipe at the paper preset's 256 x 256 network (CPU Strokers under the goal's mean;
# README), seeds 1, 3, 4, 2M strokes with decayed learning rates (seed 1 met the goal on the CPU),
# each evaluated in physics on 256 x 50 goals.
tiny2m=(--preset tiny --steps 2000000 --set "sac.hidden=[256,256]" --set sac.final_lr_fraction=0.1
  --set keep=1 --set save_every=100000000 --set eval_envs=256 --set eval_strokes=50
  --set sac.eval_every=500000)
tinyd() { RUN=runs/tiny_s${1}d experiments/device_chunk.sh stroker "$2" --seed "$1" "${tiny2m[@]}"; }
tiny1d() { tinyd 1 "$1"; }
tiny3d() { tinyd 3 "$1"; }
tiny4d() { tinyd 4 "$1"; }
# The same recipe trained in MJX physics (the "trained in physics mode"): 512 arms with 64
# updates per step keep the tiny preset's 8 strokes per update and its 250k updates; at 64 arms
# the GPU would wait on each substep's launches (launch-bound even at 512: the paper preset's
# ~9,300 strokes/s there). In forward kinematics on the CPU this size learns as well (README).
tinyp() {
  RUN=runs/tiny_p${1} experiments/device_chunk.sh stroker "$2" --mode physics --seed "$1" \
    "${tiny2m[@]}" --set sac.num_envs=512 --set sac.updates_per_step=64
}
tinyp1() { tinyp 1 "$1"; }
tinyp2() { tinyp 2 "$1"; }
# tinypb1 is tinyp1 with the tilt band (RewardScales.tilt_excess; why: the README), against
# Eq. 2 as written (tinyp1).
tinypb1() {
  RUN=runs/tiny_pb1 experiments/device_chunk.sh stroker "$1" --mode physics --seed 1 \
    "${tiny2m[@]}" --set sac.num_envs=512 --set sac.updates_per_step=64 \
    --set env.reward_scales.tilt_excess=-20
}

# The rollout's throughput: 1,024 targets in one batch, at each of $SUBSTEPS physics steps per
# stroke (default: the Stroker's 100), into DIR/unipen_digits_1024[_<substeps>].
throughput() {
  local ckpt=$1 dir=$2 s suffix
  for s in ${SUBSTEPS:-100}; do
    suffix=$([ "$s" = 100 ] || echo "_$s")
    timeout "${TP_S:-200}" python3 -m ddhrl.eval --ckpt "$ckpt" --targets shared/data/unipen_digits.npz \
      --limit 1024 --batch 1024 --substeps "$s" --out "$dir/unipen_digits_1024$suffix" 2>&1 |
      tail -n 1
  done
}

case $phase in
train)
  seconds=${2:?usage: gpu_session.sh train SECONDS JOB...}
  shift 2
  # Side by side on one GPU: each alone would leave it mostly idle (small batches).
  for job in "$@"; do "$job" "$seconds" >"$out/$job.log" 2>&1 & done
  wait
  tail -n 3 "$out"/*.log
  ;;
eval | figures | throughput)
  shift
  for parts in runs/*/*.tar.gz.aa; do  # a new machine: unpack the carried runs
    [ -f "$parts" ] || continue
    run=${parts%/*} name=${parts##*/}
    [ -d "$run/${name%%.*}" ] || cat "${parts%aa}"?? | tar -xz -C "$run"
  done
  mkdir -p runs/ego_pair "$out/$phase"
  ln -sfn ../ego/commander runs/ego_pair/commander  # the ego Commander with the one Stroker
  ln -sfn ../s5m/stroker runs/ego_pair/stroker
  for ckpt in "$@"; do
    [ "$ckpt" = pretrained ] || ckpt=runs/$ckpt
    work=runs/${ckpt##*/}  # outputs; for the shipped pair runs/pretrained
    if [ "$phase" = throughput ]; then
      mkdir -p "$work/throughput"
      throughput "$ckpt" "$work/throughput"
      tar -czf "$out/throughput/${work##*/}.tar.gz" --exclude='*/targets/*' \
        --exclude='target_*.png' -C "$work" throughput
    elif [ "$phase" = eval ]; then
      mkdir -p "$work/eval"  # the Stroker alone first: 256 arms x 50 goals in physics
      timeout 150 python3 -m experiments.stroker_drift --sim mjx --ckpt "$ckpt" --strokes 50 \
        --out "$work/eval/stroker_drift_physics.json" 2>&1 | tail -n 2
      # Batch 256 like the figures' evaluations: one compiled rollout serves both phases
      # (the condition and sync are its arguments; the compilation cache is shared).
      timeout 200 python3 -m ddhrl.eval --ckpt "$ckpt" --targets "$qd:test" --batch 256 \
        --out "$work/eval/quickdraw_test" 2>&1 | tail -n 3
      SUBSTEPS=100 throughput "$ckpt" "$work/eval"
      timeout 200 python3 -m ddhrl.eval --ckpt "$ckpt" --targets "$qd:test" --batch 256 \
        --no-sync --out "$work/eval/quickdraw_test_nosync" 2>&1 | tail -n 3
      if [ "$ckpt" != pretrained ]; then
        timeout 60 python3 -m ddhrl.policy export "$ckpt" "$work/export" 2>&1 | tail -n 1
      fi
      tar -czf "$out/eval/${work##*/}.tar.gz" --exclude='*/targets/*' -C "$work" eval \
        $([ -d "$work/export" ] && echo export)
    else
      # experiments/figures.py reads the unseen sets from ../shared/data/eval, absent there.
      [ -d ../shared/data/eval ] || { mkdir -p ../shared/data/eval &&
        cp shared/data/{unipen,omniglot}*.npz ../shared/data/eval/; }
      only=${ONLY:-4,5,8,9}
      [ "$ckpt" = pretrained ] && only=${ONLY:-8,9}  # the shipped models have no training logs
      timeout "${FIG_S:-400}" python3 -m experiments.figures --ckpt "$ckpt" --out "$work/figures" \
        --only "$only" --limit "${LIMIT:-512}" 2>&1 | tail -n 5
      tar -czf "$out/figures/${work##*/}.tar.gz" --exclude='*/targets/*' -C "$work" figures
    fi
  done
  ;;
bench)
  timeout 200 python3 -m experiments.bench_sac --num-timesteps 200000 --device-label "1x $(nvidia-smi \
    --query-gpu=name --format=csv,noheader | head -n1)" --out "$out/bench_sac_gpu.json" 2>&1 | tail -n 12
  timeout 150 python3 -m experiments.bench_mjx --envs 4096,16384 --substeps 100 --no-variants \
    --compile-cache /tmp/jaxcache --out "$out/bench_mjx_gpu.json" 2>&1 | tail -n 20
  ;;
*) echo "gpu_session.sh: unknown phase $phase" >&2; exit 2 ;;
esac
