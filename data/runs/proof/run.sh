#!/usr/bin/env bash
# The learning proof of issue 4: vices on path following and door, Panda, seed 0, 1M steps each.
# Resumable: rerun this script and each run continues where it stopped.
set -u
cd "$(dirname "$0")/../../.."
for task in path_following door; do
  out=data/runs/proof/${task}_panda_vices_s0
  if [ -f "$out/done.json" ]; then continue; fi
  resume=""; [ -f "$out/checkpoint.pt" ] && resume="--resume"
  .venv/bin/python -m vicesbook train --task "$task" --robot panda --action-space vices \
    --seed 0 --steps 1000000 --out "$out" $resume
done
