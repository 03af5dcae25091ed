#!/usr/bin/env bash
# Training runs behind RESULTS.md (run from the repo root; sequential; one core each before collector workers, all cores since).
#
#   ./scripts/train_results.sh                                   # 40 batches: traj x {VICES, RMP-VICES} x seeds 0-2,
#                                                                #   door and block x both x seed 0
#   CONTROLLERS="rmp_vices_metric_action rmp_vices_metric_grad" ./scripts/train_results.sh
#                                                                # issue 6: door x seeds 0-2 and traj x seed 0 each
#   BATCHES=160 OUTPUT=results/b160 TRAJ_SEEDS=0 ./scripts/train_results.sh
#                                                                # 160 batches (655k frames): tasks x both x seed 0
#   CONTROLLERS=rmp_vices BATCHES=160 OUTPUT=results/b160_default ./scripts/train_results.sh
#                                                                # 655k RMP-VICES with today's default tree
#   BATCHES=367 OUTPUT=results/b367 TASKS=door DOOR_SEEDS="0 1" ./scripts/train_results.sh
#   CONTROLLERS=rmp_vices BATCHES=367 OUTPUT=results/b367 TASKS=door DOOR_SEEDS=2 TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # the paper's budget, as shipped: door (RMP-VICES seeds 0-2,
#                                                                #   VICES seeds 0-1) and traj x both x seeds 0-2;
#                                                                #   ~20-30 min a run, 2 at a time
#   EXTRA='+controller.kwargs.tree_options.collision={cutoff:0.05,rest_speed:0.005,repulsion:1.0,length:0.01}' \
#     CONTROLLERS=rmp_vices BATCHES=367 OUTPUT=results/b367_planes DOOR_SEEDS="0 1" TRAJ_SEEDS=0 ./scripts/train_results.sh
#   (the same EXTRA) CONTROLLERS=rmp_vices BATCHES=160 OUTPUT=results/b160_planes TASKS=block TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # sixth session: plane dampers within 5 cm with a rest metric
#   EXTRA='+controller.kwargs.tree_options.collision={cutoff:0.05}' CONTROLLERS=rmp_vices BATCHES=367 \
#     OUTPUT=results/b367_plane_cutoff TASKS=door DOOR_SEEDS="0 1" TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # the cutoff-only door runs
#   EXTRA='+controller.kwargs.tree_options={collision:{cutoff:0.1},hand_geoms:[hand_geom]}' CONTROLLERS=rmp_vices \
#     BATCHES=367 OUTPUT=results/b367_hand TASKS=door DOOR_SEEDS="0 1 2 3" TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # seventh session: the hand free of the door plane
#   EXTRA='+controller.kwargs.tree_options={collision:{cutoff:0.2},contact_plane_collision:{cutoff:0.1},hand_geoms:[hand_geom]}' \
#     CONTROLLERS=rmp_vices BATCHES=367 OUTPUT=results/b367_split TASKS=door DOOR_SEEDS="2 3" TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # ... and the table's damper apart from the door's
#   CONTROLLERS=vices BATCHES=367 OUTPUT=results/b367 TASKS=door DOOR_SEEDS=2 TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # a third VICES door seed
#   (the split EXTRA above) ... DOOR_SEEDS="0 1" ...; CONTROLLERS=vices ... DOOR_SEEDS=3 (resumed from batch 192)
#                                                                # eighth session: 4 seeds each side
#   EXTRA='+controller.kwargs.tree_options={collision:{cutoff:0.2},contact_plane_collision:{cutoff:0.1},hand_geoms:[hand_geom],moving_planes:true}' \
#     CONTROLLERS=rmp_vices BATCHES=367 OUTPUT=results/b367_moving TASKS=door DOOR_SEEDS="0 1 2 3" TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # ... the split tree with moving planes
#   EXTRA='+controller.kwargs.tree_options={collision:{cutoff:0.2},contact_plane_collision:{cutoff:0.1,rest_speed:0.005,repulsion:1.0,length:0.01},hand_geoms:[hand_geom],moving_planes:true}' \
#     CONTROLLERS=rmp_vices BATCHES=367 OUTPUT=results/b367_hold TASKS=door DOOR_SEEDS=3 TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # ... and the door plane with a rest metric
#   EXTRA='+controller.kwargs.tree_options={planes:false}' CONTROLLERS=rmp_vices BATCHES=367 OUTPUT=results/b367_noplanes \
#     TASKS=door DOOR_SEEDS=2 TRAJ_SEEDS="" ./scripts/train_results.sh   # ablation: no plane dampers (the stalls)
#   (the moving-planes EXTRA above) ... DOOR_SEEDS="4 5" ...; CONTROLLERS=vices ... DOOR_SEEDS="4 5" ...
#   EXTRA='+controller.kwargs.tree_options={collision:{cutoff:0.05},contact_plane_collision:{cutoff:0.1},hand_geoms:[hand_geom],moving_planes:true}' \
#     CONTROLLERS=rmp_vices BATCHES=367 OUTPUT=results/b367_table5 TASKS=door DOOR_SEEDS="0 1 3" TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # ninth session: 6 door seeds each side; the table within 5 cm
#   BATCHES=367 OUTPUT=results/b367_workers TASKS="" TRAJ_SEEDS=0 ./scripts/train_results.sh
#                                                                # traj x both x seed 0 with 2 collector workers and the
#                                                                #   compiled update (the trainer's defaults since then)
#
# RMP-VICES runs train with rmp_torch.transforms.DEFAULT_TREE_OPTIONS *of the day* and record it in their config;
# the shipped results/b160 RMP-VICES runs used the joint-limit barrier at nu_b 2000 and the paper's sphere
# damper (the override in RESULTS.md), results/b160_nu_b0 and the 40-batch runs the first sessions' tree.
#
# BATCHES defaults to 40 (164k agent frames per run), a tenth of the paper's 367: see RESULTS.md.
# A finished run (checkpoints/last.pt at its budget) is resumed as a no-op, so the script can be re-run.
# Since the ninth session the door task sets tree options of its own (configs/task/door.yaml, the moving-planes tree
# above): a door RMP-VICES run started before then, with another tree, resumes only with EXTRA=task.tree_options=null
# and its own tree override (the resume check names the first differing option).
set -euo pipefail
BATCHES=${BATCHES:-40}
OUTPUT=${OUTPUT:-results}
TRAJ_SEEDS=${TRAJ_SEEDS-0 1 2}  # set but empty: no traj runs
TASKS=${TASKS-door block}       # besides traj: door (seeds DOOR_SEEDS) and block (seed 0); set but empty: none
DOOR_SEEDS=${DOOR_SEEDS:-0}
EXTRA=${EXTRA:-}                # one more Hydra override for every run, e.g. a tree option (RESULTS.md)
run() {
  python -m trainers train task="$1" controller="$2" seed="$3" collector.batches="$BATCHES" logger.progress=false \
    output_dir="$OUTPUT" ${EXTRA:+"$EXTRA"}
}
for controller in ${CONTROLLERS:-vices rmp_vices}; do
  case "$controller" in
    rmp_vices_metric_action | rmp_vices_metric_grad)  # issue 6: door is the task of the paper's reward gap
      for seed in 0 1 2; do run door "$controller" "$seed"; done
      run traj "$controller" 0
      ;;
    *)
      for task in $TASKS; do
        seeds=0
        if [ "$task" = door ]; then seeds=$DOOR_SEEDS; fi
        for seed in $seeds; do run "$task" "$controller" "$seed"; done
      done
      for seed in $TRAJ_SEEDS; do run traj "$controller" "$seed"; done
      ;;
  esac
done
