#!/usr/bin/env bash
# Training runs behind RESULTS.md (run from the repo root; runs go one after another; a run uses one core without
# collector workers and all cores with them).  Each run below is named by what differs from the defaults.
#
#   ./scripts/train_results.sh                                   # 164k frames (40 batches): traj x {VICES, RMP-VICES}
#                                                                #   x seeds 0-2, door and block x both x seed 0
#   CONTROLLERS="rmp_vices_metric_action rmp_vices_metric_grad" ./scripts/train_results.sh
#                                                                # 164k, learned metrics: door x seeds 0-2 and traj x seed 0 each
#   BATCHES=160 OUTPUT=results/b160 TRAJ_SEEDS=0 ./scripts/train_results.sh
#                                                                # 655k frames (160 batches): tasks x both x seed 0
#   CONTROLLERS=rmp_vices BATCHES=160 OUTPUT=results/b160_default ./scripts/train_results.sh
#                                                                # 655k RMP-VICES with DEFAULT_TREE_OPTIONS
#   BATCHES=367 OUTPUT=results/b367 TASKS=door DOOR_SEEDS="0 1" ./scripts/train_results.sh
#   CONTROLLERS=rmp_vices BATCHES=367 OUTPUT=results/b367 TASKS=door DOOR_SEEDS=2 TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # the paper's budget (1.5M) with DEFAULT_TREE_OPTIONS: door
#                                                                #   (RMP-VICES seeds 0-2, VICES seeds 0-1) and traj x both x
#                                                                #   seeds 0-2; ~20-30 min a run, 2 at a time
#   EXTRA='+controller.kwargs.tree_options.collision={cutoff:0.05,rest_speed:0.005,repulsion:1.0,length:0.01}' \
#     CONTROLLERS=rmp_vices BATCHES=367 OUTPUT=results/b367_planes DOOR_SEEDS="0 1" TRAJ_SEEDS=0 ./scripts/train_results.sh
#   (the same EXTRA) CONTROLLERS=rmp_vices BATCHES=160 OUTPUT=results/b160_planes TASKS=block TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # plane dampers within 5 cm with a rest metric
#   EXTRA='+controller.kwargs.tree_options.collision={cutoff:0.05}' CONTROLLERS=rmp_vices BATCHES=367 \
#     OUTPUT=results/b367_plane_cutoff TASKS=door DOOR_SEEDS="0 1" TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # door, plane dampers cut off at 5 cm only
#   EXTRA='+controller.kwargs.tree_options={collision:{cutoff:0.1},hand_geoms:[hand_geom]}' CONTROLLERS=rmp_vices \
#     BATCHES=367 OUTPUT=results/b367_hand TASKS=door DOOR_SEEDS="0 1 2 3" TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # door, the hand free of the door plane, planes within 10 cm
#   EXTRA='+controller.kwargs.tree_options={collision:{cutoff:0.2},contact_plane_collision:{cutoff:0.1},hand_geoms:[hand_geom]}' \
#     CONTROLLERS=rmp_vices BATCHES=367 OUTPUT=results/b367_split TASKS=door DOOR_SEEDS="0 1 2 3" TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # door, the split tree: the table's damper apart from the
#                                                                #   door's (table 20 cm, door plane 10 cm, hand free)
#   CONTROLLERS=vices BATCHES=367 OUTPUT=results/b367 TASKS=door DOOR_SEEDS="2 3 4 5" TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # VICES door seeds 2-5 (seed 3 was resumed from its
#                                                                #   batch-192 checkpoint)
#   EXTRA='+controller.kwargs.tree_options={collision:{cutoff:0.2},contact_plane_collision:{cutoff:0.1},hand_geoms:[hand_geom],moving_planes:true}' \
#     CONTROLLERS=rmp_vices BATCHES=367 OUTPUT=results/b367_moving TASKS=door DOOR_SEEDS="0 1 2 3 4 5" TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # door, the split tree with moving planes (the door's own
#                                                                #   tree, configs/task/door.yaml: without EXTRA it is the default)
#   EXTRA='+controller.kwargs.tree_options={collision:{cutoff:0.2},contact_plane_collision:{cutoff:0.1,rest_speed:0.005,repulsion:1.0,length:0.01},hand_geoms:[hand_geom],moving_planes:true}' \
#     CONTROLLERS=rmp_vices BATCHES=367 OUTPUT=results/b367_hold TASKS=door DOOR_SEEDS=3 TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # ... and a rest metric on the door plane
#   EXTRA='+controller.kwargs.tree_options={planes:false}' CONTROLLERS=rmp_vices BATCHES=367 OUTPUT=results/b367_noplanes \
#     TASKS=door DOOR_SEEDS=2 TRAJ_SEEDS="" ./scripts/train_results.sh   # door, no plane dampers
#   EXTRA='+controller.kwargs.tree_options={collision:{cutoff:0.05},contact_plane_collision:{cutoff:0.1},hand_geoms:[hand_geom],moving_planes:true}' \
#     CONTROLLERS=rmp_vices BATCHES=367 OUTPUT=results/b367_table5 TASKS=door DOOR_SEEDS="0 1 3" TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # door, moving planes with the table's damper within 5 cm
#   EXTRA='loss.entropy_coef=0.01' CONTROLLERS=rmp_vices BATCHES=367 OUTPUT=results/b367_entropy TASKS=door \
#     DOOR_SEEDS="1 3" TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # door, the door's own tree, PPO with an entropy bonus
#   EXTRA='model.scale_lb=0.5' CONTROLLERS=rmp_vices BATCHES=367 OUTPUT=results/b367_scale_floor TASKS=door \
#     DOOR_SEEDS="1 3" TRAJ_SEEDS="" ./scripts/train_results.sh
#                                                                # door, the door's own tree, a floor of 0.5 under the
#                                                                #   actor's noise scale (it never bound: RESULTS.md)
#   BATCHES=367 OUTPUT=results/b367_workers TASKS="" TRAJ_SEEDS=0 ./scripts/train_results.sh
#                                                                # traj x both x seed 0 with 2 collector workers and the
#                                                                #   compiled update (the trainer's defaults)
#
# RMP-VICES runs train with the rmp_torch.transforms.DEFAULT_TREE_OPTIONS of their code and record it in their config;
# the shipped results/b160 RMP-VICES runs used the joint-limit barrier at nu_b 2000 and the paper's sphere
# damper (the override in RESULTS.md), results/b160_nu_b0 and the 40-batch runs trainers.config.LEGACY_TREE_OPTIONS.
#
# BATCHES defaults to 40 (164k agent frames per run), a tenth of the paper's 367: see RESULTS.md.
# A finished run (checkpoints/last.pt at its budget) is resumed as a no-op, so the script can be re-run.
# The door task sets tree options of its own (configs/task/door.yaml, the moving-planes tree above): a shipped door
# RMP-VICES run with another tree resumes only with EXTRA=task.tree_options=null and its own tree override (the resume
# check names the first differing option).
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
    rmp_vices_metric_action | rmp_vices_metric_grad)  # learned metrics: door is the task of the paper's reward gap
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
