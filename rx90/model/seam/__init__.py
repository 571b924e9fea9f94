"""A weld seam, thesis 5.5: its geometry and Cartesian path, one seam run (nonlinear or LTV) and its path
error in the seam frame, the highest speed, error bands, workpiece placements in a cell, and a program
compensated for the model (static inverse and iterative learning)."""

from rx90.model.seam.cartesian import CartesianPath
from rx90.model.seam.geometry import SeamGeometry, SeamPath, seam_path
from rx90.model.seam.run import SimulationRun, in_seam_frame, run_one, seam_path_error, static_sag
from rx90.model.seam.speed import MaxSpeedResult, find_max_speed, linearise_path
from rx90.model.seam.bands import PathErrorBand, path_error_band
from rx90.model.seam.placement import Cell, evaluate_row, parse_cell
from rx90.model.seam.compensate import CompensatedProgram, compensate_program, compensate_seam, static_program

__all__ = [
    "CartesianPath", "SeamGeometry", "SeamPath", "seam_path", "SimulationRun", "in_seam_frame", "run_one",
    "seam_path_error", "static_sag", "MaxSpeedResult", "find_max_speed", "linearise_path",
    "PathErrorBand", "path_error_band", "Cell", "evaluate_row", "parse_cell", "CompensatedProgram",
    "compensate_program", "compensate_seam", "static_program"]
