#!/usr/bin/env bash
# One chunk of a long training run on a machine that is lent for minutes at a time (the GPU
# `device`), continued from call to call.
#
#   experiments/device_chunk.sh NAME SECONDS [trainer flags...]
#
# NAME is commander or stroker. If runs/device/NAME.tar.gz exists (the previous chunk's
# result, carried into the checkout), it is unpacked and the run resumes; then
# `python -m ddhrl.train_NAME --out runs/device --time-limit SECONDS` trains until done or
# out of time (checkpointed either way), and runs/device/NAME (checkpoints without the replay
# buffer, metrics, sketch PNGs) is packed into $OUT/NAME.tar.gz (or runs/device/ without
# $OUT) for the next call. The trainer's exit status is this script's.
set -uo pipefail
name=${1:?usage: device_chunk.sh commander|stroker SECONDS [flags]}
seconds=${2:?usage: device_chunk.sh commander|stroker SECONDS [flags]}
shift 2
case $name in commander|stroker) ;; *) echo "device_chunk: NAME must be commander or stroker" >&2; exit 2;; esac
run=runs/device
mkdir -p "$run"
resume=()
if [ -f "$run/$name.tar.gz" ]; then
  tar -xzf "$run/$name.tar.gz" -C "$run" || { echo "device_chunk: cannot unpack $run/$name.tar.gz" >&2; exit 2; }
  resume=(--resume)
fi
python3 -m "ddhrl.train_$name" --out "$run" --time-limit "$seconds" --no-progress "${resume[@]}" "$@"
rc=$?
if [ -d "$run/$name" ]; then
  tar -czf "${OUT:-$run}/$name.tar.gz" -C "$run" "$name" && echo "device_chunk: packed ${OUT:-$run}/$name.tar.gz"
fi
exit $rc
