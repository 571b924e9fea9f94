# 90 degree corner, welding head following the seam orientation (thesis 5.5.2): r = 100 mm at
# 100 mm/s. The head turns by 90 degrees about the beam through the blend.
kind: seam
name: corner_follow
description: 90 deg corner, orientation follows the seam, thesis 5.5.2
type: corner
workpiece: {xyz: [0.50, -0.25, 0.30], rpy: [0.0, 0.0, 0.0]}
points:
  - ["0 mm", "0 mm", "0 mm"]
  - ["0 mm", "400 mm", "0 mm"]
  - ["250 mm", "400 mm", "0 mm"]
radius: "100 mm"
speed: "100 mm/s"
orientation: follow
tolerance: {lateral: "0.1 mm", vertical: "0.1 mm"}
ik: {shoulder: right, elbow: up, wrist: noflip}
