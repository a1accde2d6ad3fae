# The airplane cell with the example plug-in's dry-run arms (type dryrun_arm, from the
# paperbot-dryrun package) beside a simulated feeder, holder rack and cameras. The arms move
# nothing and log every command with its planned duration; the simulated world sees what they
# say they did, so the tree folds, throws and measures a simulated plane. After
#
#   pip install -e cell/examples/paperbot-dryrun
#
# run it with
#
#   paperbot run airplane --cell cell/examples/paperbot-dryrun/airplane-dryrun.yaml --trials 2
name: airplane-dryrun
tick_hz: 50
devices:
  folder: {type: dryrun_arm, tool: gripper, park: [200, 250, 300]}
  presser: {type: dryrun_arm, tool: presser, park: [450, 250, 300]}
  feeder: {type: sim_feeder, feed_s: 0.2}
  holders: {type: sim_holder_rack, count: 20, slot: [600, 150, 40]}
  cameras: {type: sim_cameras, background_s: 0.1, locate_s: 0.1}
