# The whole real airplane cell of the paper: two xArm 7 arms, the inkjet printer that feeds a
# sheet by printing a blank page, and two ceiling cameras over the runway; the holder rack is a
# counted fixture (a slot the presser picks from: nothing to drive). Put your addresses
# in, tape the floor markers (README, "Running on a real cell"), then:
#
#   paperbot cell check cell/examples/airplane-real.yaml --connect
#   paperbot run airplane --cell cell/examples/airplane-real.yaml --trials 1
#
# with a hand on the emergency stop for the first run.
name: airplane-real
tick_hz: 10
devices:
  folder:
    type: xarm
    host: 192.168.1.21
    tool: gripper            # the xArm Gripper (TCP 172 mm below the flange)
    base: [0, 100, 0, 0]
    park: [200, 250, 300]
    speed_mm_s: 150
    acceleration_mm_s2: 2000
    workspace: {x: [-250, 650], y: [-450, 450], z: [-5, 700]}
    swing: {joint: 2, direction: 1, windup_deg: 15, end_deg: 90, speed_deg_s: 180}
  presser:
    type: xarm
    host: 192.168.1.22
    tool: presser            # the soft presser with the vacuum cup (TCP 61 mm)
    base: [600, -300, 0, 90]
    park: [450, 250, 300]
    speed_mm_s: 150
    acceleration_mm_s2: 2000
    workspace: {x: [0, 800], y: [-500, 400], z: [-5, 600]}
  feeder:
    type: ipp_feeder
    uri: ipp://192.168.1.40/ipp/print   # the inkjet printer; one blank page loads one sheet
    timeout_s: 25
  holders: {type: holder_rack, count: 200, slot: [600, 150, 40]}   # refill it and set count before a resume
  cameras:
    type: opencv_cameras
    near: 0                              # /dev/video0: the camera over the first half of the runway
    far: 2                               # /dev/video2; `v4l2-ctl --list-devices` shows which node is which
    settle_s: 2.0
