# The corner of corner_follow.yaml (thesis 5.5.2: r = 100 mm at 100 mm/s, head following the seam)
# with a curvature-continuous blend: the curvature rises from 0 to 1/r and back, so the head's yaw
# rate has no step where the corner meets the lines (README: what limits a corner).
kind: seam
name: corner_follow_g2
description: 90 deg corner, orientation follows the seam, curvature-continuous blend
type: corner
workpiece: {xyz: [0.50, -0.25, 0.30], rpy: [0.0, 0.0, 0.0]}
points:
  - ["0 mm", "0 mm", "0 mm"]
  - ["0 mm", "400 mm", "0 mm"]
  - ["250 mm", "400 mm", "0 mm"]
radius: "100 mm"
blend: g2
speed: "100 mm/s"
orientation: follow
tolerance: {lateral: "0.1 mm", vertical: "0.1 mm"}
ik: {shoulder: right, elbow: up, wrist: noflip}
