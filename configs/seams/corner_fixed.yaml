# 90 degree corner with a fixed welding-head orientation (thesis 5.5.3): r = 50 mm at 100 mm/s.
kind: seam
name: corner_fixed
description: 90 deg corner, fixed head orientation, thesis 5.5.3
type: corner
workpiece: {xyz: [0.50, -0.25, 0.30], rpy: [0.0, 0.0, 0.0]}
points:
  - ["0 mm", "0 mm", "0 mm"]
  - ["0 mm", "400 mm", "0 mm"]
  - ["250 mm", "400 mm", "0 mm"]
radius: "50 mm"
speed: "100 mm/s"
orientation: fixed
tolerance: {lateral: "0.1 mm", vertical: "0.1 mm"}
ik: {shoulder: right, elbow: up, wrist: noflip}
