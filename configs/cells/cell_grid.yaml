# A 3 x 3 grid of workpiece positions on the table: the part shifted by x and y in the robot base
# frame from the pose its seam files describe (rx90/model/seam/placement.py; README "Planning a cell").
# rx90 sweep draws the highest feasible speed over it as a heat map.
kind: cell
name: table_grid
description: the workpiece shifted over a 200 mm x 200 mm square of the table
pivot: ["600 mm", "0 mm", "300 mm"]
grid:
  x: {from: "-100 mm", to: "100 mm", count: 3}
  y: {from: "-100 mm", to: "100 mm", count: 3}
