# Door opening (paper §IV-A-2, VICES door task): envs.DoorEnv.
name: door
env_class: DoorEnv
env_kwargs: {}
# RMP-tree options for every controller with a tree (build_rmp_vices_tree; a controller's own tree_options override
# them per top-level key, trainers/config.py).  task.tree_options=null drops them (={} would merge, changing nothing).
# The door is the one task whose planes move and whose hand must touch one (results/b367_moving, RESULTS.md):
# - hand_geoms + contact_plane_collision: the door panel guards the arm within 10 cm but not the hand, which must
#   take the grip (the paper's half-space brakes every control point, the hand too: RESULTS.md, "The hand at the door");
# - moving_planes: the panel's damper sees it swing open into the wrist (RESULTS.md, "The door moves");
# - collision.cutoff 0.2: the other plane (the table) keeps its own damper, within 20 cm.  Within 5 cm the policies
#   learned to reach the grip with the wrist bent to its limit and opened the door only with exploration noise
#   (RESULTS.md, "The table's range").
tree_options:
  collision: {cutoff: 0.2}
  contact_plane_collision: {cutoff: 0.1}
  hand_geoms: [hand_geom]
  moving_planes: true
