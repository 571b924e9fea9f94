# Not a weld: a calibration run before welding (the laser off), logged like a seam, for
# `rx90 fit-tracking`: starts and stops, three corners (left, right, left) with the head following the path (the
# wrist turns quickly there, as at a real corner) and straight stretches, away from the demo's
# seams (another place, other radii, another speed). The model's closed loop is fitted on its
# tracking error, then predicts the seams it has not seen.
kind: seam
name: calibration
description: calibration run for rx90 fit-tracking (three corners, head following)
type: polyline
workpiece: {xyz: [0.55, -0.30, 0.30], rpy: [0.0, 0.0, 0.0]}
points:
  - ["0 mm", "0 mm", "0 mm"]
  - ["200 mm", "0 mm", "0 mm"]
  - ["200 mm", "150 mm", "0 mm"]
  - ["350 mm", "150 mm", "0 mm"]
  - ["350 mm", "300 mm", "0 mm"]
radii: ["60 mm", "50 mm", "60 mm"]
speed: "100 mm/s"
orientation: follow
tolerance: {lateral: "0.1 mm", vertical: "0.1 mm"}
ik: {shoulder: right, elbow: up, wrist: noflip}
