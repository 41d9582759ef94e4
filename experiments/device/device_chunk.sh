#!/usr/bin/env bash
# One chunk of a long training run on a GPU machine held for a limited time at a stretch (a
# scheduler's job, a lent machine), continued from chunk to chunk, on the same machine or not.
#
#   experiments/device/device_chunk.sh RECIPE SECONDS [SEED]
#
# RECIPE names a recipe of `python -m ddhrl.cli.recipes list` (SEED: another seed than the
# recipe's); SECONDS is the chunk's training time. RUN (default runs/RECIPE, or
# runs/RECIPE_sSEED; runs/RECIPE_ROBOT[_sSEED] with $ROBOT) is the run directory, so that several
# runs can share a machine. If RUN/TRAINER.tar.gz.* exists (TRAINER: the recipe's, commander or
# stroker; the previous chunk's pack, carried to this machine), it is unpacked and the run
# resumes, as it does from RUN/TRAINER's own checkpoints (a machine that kept runs/ since the
# last chunk); then `python -m ddhrl.cli.recipes train RECIPE --out RUN --time-limit SECONDS`
# (and `--robot $ROBOT`) trains until done or out of time (checkpointed either way), and
# RUN/TRAINER (checkpoints, metrics, sketch PNGs) is packed into
# $OUT/<basename of RUN>/TRAINER.tar.gz.aa, .ab, ... (RUN/ without $OUT) for the next chunk. The trainer's exit status is this script's; a TERM (e.g. from an outer `timeout`)
# stops the trainer at its next chunk end, checkpointed, and the run is still packed.
#
# Environment:
#   ROBOT=ARM     train a Stroker recipe on arm ARM (`recipes train --robot`, e.g. panda; the
#                 recipe's arm otherwise; a Commander recipe refuses it);
#   STEPS=N       stop the run at N env steps in all (the recipe's otherwise; `recipes train
#                 --steps`), so that a later chunk resumes it at a chosen step;
#   PART_SIZE=S   the pack's parts' size, as `split -b` reads it (default 1G: one part), for a
#                 machine that returns files of limited size;
#   PACK=actor    pack only what evaluating the run needs: the latest step's actor
#                 (`python -m ddhrl.cli.policy export`), config, metrics, TensorBoard events,
#                 the best-validated actor and the last sketch grid, without the critics' and
#                 optimisers' state; the run cannot resume from it. For runs that finish in
#                 one chunk, so that many fit in what the machine returns.
set -uo pipefail
recipe=${1:?usage: device_chunk.sh RECIPE SECONDS [SEED]}
seconds=${2:?usage: device_chunk.sh RECIPE SECONDS [SEED]}
seed=${3:-}
part_size=${PART_SIZE:-1G}
name=$(python3 -m ddhrl.cli.recipes trainer "$recipe") || exit 2
robot=${ROBOT:-}
run=${RUN:-runs/$recipe${robot:+_$robot}${seed:+_s$seed}}
pack=${OUT:+$OUT/$(basename "$run")}
pack=${pack:-$run}
mkdir -p "$run" "$pack"
resume=()
parts=("$run/$name".tar.gz.??)
if [ -f "${parts[0]}" ]; then
  cat "${parts[@]}" | tar -xz -C "$run" || { echo "device_chunk: cannot unpack ${parts[*]}" >&2; exit 2; }
  resume=(--resume)
elif compgen -G "$run/$name/[0-9]*" >/dev/null; then
  resume=(--resume)  # a machine kept warm since the last call still holds the run itself
fi
python3 -m ddhrl.cli.recipes train "$recipe" --out "$run" --time-limit "$seconds" \
  ${seed:+--seed "$seed"} ${robot:+--robot "$robot"} ${STEPS:+--steps "$STEPS"} \
  "${resume[@]}" &
trainer=$!
# A TERM or INT here (e.g. an outer `timeout`) goes to the trainer, which stops at its next
# chunk end with a checkpoint; the run is packed all the same.
trap 'kill -TERM "$trainer" 2>/dev/null' TERM INT
wait "$trainer"
rc=$?
while kill -0 "$trainer" 2>/dev/null; do wait "$trainer"; rc=$?; done
if [ -d "$run/$name" ]; then
  rm -f "$pack/$name".tar.gz.??
  if [ "${PACK:-full}" = actor ]; then
    stage=$(mktemp -d)
    python3 -m ddhrl.cli.policy export "$run/$name" "$stage/$name" >/dev/null || rc=2
    for f in "$run/$name"/*; do
      case ${f##*/} in [0-9]* | sketches_*.png | config.json) ;; *) cp -r "$f" "$stage/$name/" ;; esac
    done
    last=$(ls "$run/$name"/sketches_*.png 2>/dev/null | tail -n 1)
    [ -z "$last" ] || cp "$last" "$stage/$name/"
    [ -f "$stage/$name/actor.msgpack" ] &&
      tar -cz -C "$stage" "$name" | split -b "$part_size" - "$pack/$name.tar.gz."
    rm -rf "$stage"
  else
    tar -cz -C "$run" "$name" | split -b "$part_size" - "$pack/$name.tar.gz."
  fi
  ls "$pack/$name".tar.gz.?? >/dev/null 2>&1 &&
    echo "device_chunk: packed $(ls "$pack/$name".tar.gz.?? | tr '\n' ' ')"
fi
exit $rc
