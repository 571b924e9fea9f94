# Not a weld: a second calibration run, the laser off: long straight stretches and wide,
# curvature-continuous corners where the wrist creeps and reverses slowly inside pre-sliding.
kind: seam
name: calibration_gentle
description: calibration run for rx90 fit-tracking (wide g2 corners, slow wrist)
type: polyline
workpiece: {xyz: [0.35, -0.35, 0.35], rpy: [0.0, 0.0, 0.0]}
points:
  - ["0 mm", "0 mm", "0 mm"]
  - ["0 mm", "250 mm", "0 mm"]
  - ["400 mm", "250 mm", "0 mm"]
  - ["400 mm", "500 mm", "0 mm"]
radii: ["100 mm", "100 mm"]
blend: g2
speed: "100 mm/s"
orientation: follow
tolerance: {lateral: "0.1 mm", vertical: "0.1 mm"}
ik: {shoulder: right, elbow: up, wrist: noflip}
