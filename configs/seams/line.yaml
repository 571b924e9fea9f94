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
# Ramped sine bounded by its peak path acceleration, as a robot program sets it (an acceleration,
# not a ramp time): 0.8 m/s^2 is the thesis's 0.25 s ramp at 100 mm/s (peak 2 V / T_a); at higher
# speeds the ramp lengthens (0.75 s at 300 mm/s, 1.25 s at 500 mm/s). [est] the thesis (5.5.1,
# C.1) repeats the experiment at higher speeds without stating the ramps; a fixed 0.25 s would mean
# 4 m/s^2 at 500 mm/s, five times the acceleration of the validated 100 mm/s run.
profile: {kind: ramped_sine, max_acceleration: "0.8 m/s^2", rest_before: "1 s", rest_after: "1 s"}
orientation: follow
beam: [0.0, 0.0, -1.0]          # laser straight down onto the workpiece
tolerance: {lateral: "0.1 mm", vertical: "0.1 mm"}
ik: {shoulder: right, elbow: up, wrist: noflip}
