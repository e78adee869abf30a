#!/usr/bin/env bash
# Saved training runs, carried from one device machine to the next.
#   bash lab/gpu_state.sh pack RUNS_DIR OUT_DIR [MAX_STATE_BYTES] [MAX_TOTAL_BYTES]
#     the unfinished runs of RUNS_DIR (a state.npz, no final.json) whose state.npz has at most
#     MAX_STATE_BYTES (60 MB) go, as one .tar.gz of at most MAX_TOTAL_BYTES (40 MB), into
#     OUT_DIR/state_part_* pieces of 15 MiB (a device call returns files of up to 16 MiB)
#   bash lab/gpu_state.sh unpack STATE_DIR RUNS_DIR
#     puts the runs of STATE_DIR/state_part_* into RUNS_DIR, except those RUNS_DIR already saved
#     (a warm machine's own copy of a run is at least as recent as the one it returned)
set -euo pipefail
cmd=${1:-}
case $cmd in
  pack)
    runs=$2 out=$3 max_state=${4:-60000000} max_total=${5:-40000000}
    saved=()
    for d in "$runs"/*/; do
      d=${d%/}
      [ -e "$d/state.npz" ] && [ ! -e "$d/final.json" ] && [ "$(stat -c %s "$d/state.npz")" -le "$max_state" ] \
        && saved+=("$(basename "$d")")
    done
    [ ${#saved[@]} -eq 0 ] && { echo "state: no unfinished run to return"; exit 0; }
    tmp=$(mktemp)
    tar -czf "$tmp" -C "$runs" "${saved[@]}"
    size=$(stat -c %s "$tmp")
    if [ "$size" -le "$max_total" ]; then
      mkdir -p "$out" && split -b 15m "$tmp" "$out/state_part_" && echo "state: $size bytes: ${saved[*]}"
    else
      echo "state: $size bytes, over $max_total, not returned: ${saved[*]}"
    fi
    rm -f "$tmp" ;;
  unpack)
    src=$2 runs=$3
    ls "$src"/state_part_* >/dev/null 2>&1 || { echo "state: nothing in $src"; exit 0; }
    tmp=$(mktemp -d)
    cat "$src"/state_part_* | tar -xzf - -C "$tmp"
    mkdir -p "$runs"
    for d in "$tmp"/*/; do
      name=$(basename "$d")
      if [ -e "$runs/$name/state.npz" ]; then echo "state: kept $runs/$name"
      else rm -rf "${runs:?}/$name"; mv "$d" "$runs/" && echo "state: unpacked $name"; fi
    done
    rm -rf "$tmp" ;;
  *) echo "usage: lab/gpu_state.sh pack RUNS_DIR OUT_DIR [MAX_STATE_BYTES] [MAX_TOTAL_BYTES] | unpack STATE_DIR RUNS_DIR" >&2
     exit 2 ;;
esac
