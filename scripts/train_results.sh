#!/usr/bin/env bash
# Training runs behind RESULTS.md (run from the repo root; sequential, one core each).
# BATCHES defaults to 40 (164k agent frames per run), a tenth of the paper's 367: see RESULTS.md.
# A finished run (checkpoints/last.pt at its budget) is resumed as a no-op, so the script can be re-run.
set -euo pipefail
BATCHES=${BATCHES:-40}
run() { python -m trainers train task="$1" controller="$2" seed="$3" collector.batches="$BATCHES" logger.progress=false; }
for controller in ${CONTROLLERS:-vices rmp_vices}; do
  if [ "$controller" = rmp_vices_metric_action ]; then run door "$controller" 0; continue; fi  # issue 6: door, one seed so far
  for task in traj door block; do run "$task" "$controller" 0; done
  for seed in 1 2; do run traj "$controller" "$seed"; done
done
