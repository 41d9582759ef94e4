#!/usr/bin/env bash
# One chunk of a long training run on a machine that is lent for minutes at a time (the GPU
# `device`), continued from call to call.
#
#   experiments/device_chunk.sh NAME SECONDS [trainer flags...]
#
# NAME is commander or stroker; RUN (default runs/device) is the run directory, so that several
# runs can share a call. If RUN/NAME.tar.gz.* exists (the previous chunk's result, in 15 MB
# parts because `device` returns files of at most 16 MiB; carried into the checkout), it is
# unpacked and the run resumes; then
# `python -m ddhrl.train_NAME --out RUN --time-limit SECONDS` trains until done or out of time
# (checkpointed either way), and RUN/NAME (checkpoints, metrics, sketch PNGs) is packed into
# $OUT/<basename of RUN>/NAME.tar.gz.aa, .ab, ... (RUN/ without $OUT) for the next call. Pass
# `--set save_replay=false` where the replay buffer would make the archive too big to carry.
# The trainer's exit status is this script's; a TERM (e.g. from an outer `timeout`) stops the
# trainer at its next chunk end, checkpointed, and the run is still packed.
set -uo pipefail
name=${1:?usage: device_chunk.sh commander|stroker SECONDS [flags]}
seconds=${2:?usage: device_chunk.sh commander|stroker SECONDS [flags]}
shift 2
case $name in commander|stroker) ;; *) echo "device_chunk: NAME must be commander or stroker" >&2; exit 2;; esac
run=${RUN:-runs/device}
pack=${OUT:+$OUT/$(basename "$run")}
pack=${pack:-$run}
mkdir -p "$run" "$pack"
resume=()
parts=("$run/$name".tar.gz.??)
if [ -f "${parts[0]}" ]; then
  cat "${parts[@]}" | tar -xz -C "$run" || { echo "device_chunk: cannot unpack ${parts[*]}" >&2; exit 2; }
  resume=(--resume)
fi
python3 -m "ddhrl.train_$name" --out "$run" --time-limit "$seconds" --no-progress "${resume[@]}" "$@" &
trainer=$!
# A TERM or INT here (e.g. an outer `timeout`) goes to the trainer, which stops at its next
# chunk end with a checkpoint; the run is packed all the same.
trap 'kill -TERM "$trainer" 2>/dev/null' TERM INT
wait "$trainer"
rc=$?
while kill -0 "$trainer" 2>/dev/null; do wait "$trainer"; rc=$?; done
if [ -d "$run/$name" ]; then
  rm -f "$pack/$name".tar.gz.??
  tar -cz -C "$run" "$name" | split -b 15M - "$pack/$name.tar.gz." &&
    echo "device_chunk: packed $(ls "$pack/$name".tar.gz.?? | tr '\n' ' ')"
fi
exit $rc
