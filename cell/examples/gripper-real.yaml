# The whole real kirigami gripper cell: two xArm 7 arms with xArm Grippers, a GRBL drag-knife
# plotter that cuts each design's pattern from a 3-inch sheet on its sticky mat, and the pull-test
# fixture's two load cells (HX711 amplifiers read by a board that prints `millis,left,right` at
# 80 Hz). Put your addresses and ports in, calibrate each load cell with a known weight
# (counts_per_newton = (counts with the weight - counts without) / (its mass x 9.81)), place a
# sheet on the mat at sheet_origin_mm, then:
#
#   paperbot cell check cell/examples/gripper-real.yaml --connect
#   paperbot run gripper --cell cell/examples/gripper-real.yaml --trials 1
#
# with a hand on the emergency stop for the first run. The cutter's G-code for a design is what
# `cell/sheet/cut_pattern.py` writes with the knife below; each trial keeps its cut.svg and
# cut.png in RUN_DIR/trials/NNNN/. A cutter that boots in alarm lock refuses the first cut and
# the tree's recover_cutter step unlocks it ($X, or $H with `homing: true`).
name: gripper-real
task: gripper
tick_hz: 10
mat: [450, -300, 0]          # where the cut sheet's centre lies on the cutter's mat (cell frame, mm)
fixture: [450, 0, 0]         # the centre of the object on the pull-test fixture
object_size_cm: 5.0
devices:
  left_arm:
    type: xarm
    host: 192.168.1.21
    tool: gripper            # the xArm Gripper (TCP 172 mm below the flange)
    base: [100, 0, 0, 0]
    park: [250, 150, 250]
    speed_mm_s: 150
    workspace: {x: [-300, 600], y: [-600, 450], z: [-5, 700]}
  right_arm:
    type: xarm
    host: 192.168.1.22
    tool: gripper
    base: [800, 0, 0, 180]
    park: [650, 150, 250]
    speed_mm_s: 150
    workspace: {x: [300, 1100], y: [-450, 450], z: [-5, 700]}
  cutter:
    type: grbl_cutter
    port: /dev/serial/by-id/usb-1a86_USB_Serial-if00-port0   # the plotter's CH340; or socket://host:port
    baud: 115200
    feed_mm_min: 600
    knife: {up_z_mm: 3.0, down_z_mm: -0.3, plunge_mm_min: 120}
    sheet_origin_mm: [20, 20]    # the sheet's lower-left corner on the mat, in the cutter's coordinates
    homing: false
  load_cells:
    type: hx711_load_cells
    port: /dev/serial/by-id/usb-Arduino_LLC_Arduino_Nano_Every-if00
    baud: 115200
    calibration:
      left: {counts_per_newton: 42800}
      right: {counts_per_newton: 43150}
    tare_s: 0.5
