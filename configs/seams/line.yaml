# Straight seam of thesis 5.4 / 5.5.1: 975 mm across the workspace at 100 mm/s, the head following
# the seam. The line passes closest to axis 1 after about 412 mm, where joints 2, 3 and 5 reverse.
kind: seam
name: line
description: straight line, thesis 5.4 and 5.5.1
type: line
workpiece: {xyz: [0.60, -0.4125, 0.30], rpy: [0.0, 0.0, 0.0]}   # workpiece frame in the robot base frame [m]
points:
  - ["0 mm", "0 mm", "0 mm"]
  - ["0 mm", "975 mm", "0 mm"]
speed: "100 mm/s"
profile: {kind: ramped_sine, acceleration_time: "0.25 s", rest_before: "1 s", rest_after: "1 s"}
orientation: follow
beam: [0.0, 0.0, -1.0]          # laser straight down onto the workpiece
tolerance: {lateral: "0.1 mm", vertical: "0.1 mm"}
ik: {shoulder: right, elbow: up, wrist: noflip}
