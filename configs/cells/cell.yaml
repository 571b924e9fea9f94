# Five places where the workpiece of the demo seams can sit in the welding cell (thesis fig 1.5,
# step 2: the placement an engineer would otherwise choose by hand). Each placement moves the whole
# part rigidly from the pose its seam files describe: turned by rpy about the pivot, then shifted by
# xyz, both in the robot base frame (rx90/model/seam/placement.py; README "Planning a cell").
kind: cell
name: demo_cell
description: the demo seams' workpiece at its nominal place, nearer, farther, raised and turned
pivot: ["600 mm", "0 mm", "300 mm"]     # about the middle of the demo seams, robot base frame
placements:
  - {name: nominal}
  - {name: nearer, xyz: ["-100 mm", "0 mm", "0 mm"]}
  - {name: farther, xyz: ["100 mm", "0 mm", "0 mm"]}
  - {name: raised, xyz: ["0 mm", "0 mm", "150 mm"]}
  - {name: turned, rpy: ["0 deg", "0 deg", "20 deg"]}
