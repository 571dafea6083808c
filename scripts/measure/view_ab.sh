#!/usr/bin/env bash
# Interleaved before/after pairs of `cdmp view`'s tick cost and CPU share by thread, moving
# (--feed: a swinging arm's slow states at 50 Hz) and held (--hold: a real-time cell, the
# generator holding), each with a Foxglove client subscribed to every channel.
#   BASE: a checkout of the before tree (git worktree add --detach /tmp/view_base9 <commit>)
# Usage: nice -n 10 scripts/measure/view_ab.sh /tmp/view_base9 3 15 > out.jsonl
set -u
base=${1:?before tree}; pairs=${2:-3}; window=${3:-15}
root=$(cd "$(dirname "$0")/../.." && pwd)
py="$root/.venv/bin/python"
for i in $(seq "$pairs"); do
  for mode in --feed --hold; do
    for tree in before after; do
      if [ "$tree" = before ]; then pp="$base"; else pp="$root"; fi
      out=$(PYTHONPATH="$pp" "$py" "$root/scripts/measure/view_profile.py" "$mode" \
            --no-profile --window "$window" 2>/dev/null | head -1)
      echo "{\"pair\": $i, \"mode\": \"${mode#--}\", \"tree\": \"$tree\", \"result\": $out}"
    done
  done
done
