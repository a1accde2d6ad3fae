# The airplane cell with two real xArm 7 arms; the feeder, the holder rack and the cameras are
# simulated (the landing comes from the simulated physics, the folds from where the real arms laid
# the corners). A dry run against two controller emulators on loopback:
#
#   paperbot emulate xarm --host 127.0.0.21 &
#   paperbot emulate xarm --host 127.0.0.22 &
#   paperbot cell check cell/examples/two-xarms.yaml --connect
#   paperbot run airplane --cell cell/examples/two-xarms.yaml --trials 3
#
# For real arms: put each controller's address in `host`, measure where each arm's base stands in
# the cell frame (`base`: x, y, z in mm and yaw in degrees; the frame's origin is the corner of the
# folding table, z up), and check the park poses, the workspace boxes and the swing before the
# first run with `paperbot cell check --connect`. Every target is checked against `workspace` and
# `joint_limits_deg` before it is sent.
name: two-xarms
tick_hz: 10
devices:
  folder:
    type: xarm
    host: 127.0.0.21
    tool: gripper            # the xArm Gripper (TCP 172 mm below the flange)
    base: [0, 100, 0, 0]
    park: [200, 250, 300]
    speed_mm_s: 150          # careful paper handling; the xArm 7 allows up to 1000
    acceleration_mm_s2: 2000
    workspace: {x: [-250, 650], y: [-450, 450], z: [-5, 700]}
    swing: {joint: 2, direction: 1, windup_deg: 15, end_deg: 90, speed_deg_s: 180}
  presser:
    type: xarm
    host: 127.0.0.22
    tool: presser            # the soft presser with the vacuum cup (TCP 61 mm)
    base: [600, -300, 0, 90]
    park: [450, 250, 300]
    speed_mm_s: 150
    acceleration_mm_s2: 2000
    workspace: {x: [0, 800], y: [-500, 400], z: [-5, 600]}
  feeder:  {type: sim_feeder}
  holders: {type: sim_holder_rack, count: 200, slot: [600, 150, 40]}
  cameras: {type: sim_cameras}
