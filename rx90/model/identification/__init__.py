"""Identification of the parameter-linear model, thesis chapter 4: the excitation trajectory (4.4.1), parallel
filtering, the problem and its truncated SVD with null-space shaping (4.3), the physically consistent estimator,
and the closed-loop estimators (weighted least squares, IDIM-IV, DIDIM: :mod:`.instrumental`)."""

from rx90.model.identification.excitation import ExcitationConstraints, FourierTrajectory, design_excitation
from rx90.model.identification.parallel_filter import ParallelFilter, default_filter
from rx90.model.identification.problem import Problem, Record, build_problem, raw_residuals, row_scaling_of
from rx90.model.identification.solvers import (
    RunningLeastSquares, TruncatedSVDIdentifier, choose_rank, cross_validated_rank, link_realisability)
from rx90.model.identification.consistent import ConsistentIdentifier
from rx90.model.identification.estimate import (PAYLOAD_NOT_IDENTIFIABLE, PayloadEstimate, estimate_candidates,
                                                identify_parameters, identify_records, payload_estimate)
from rx90.model.identification.instrumental import IVResult, identify_iv, simulated_motion

__all__ = [
    "ExcitationConstraints", "FourierTrajectory", "design_excitation", "ParallelFilter",
    "default_filter", "Problem", "Record", "build_problem", "raw_residuals", "RunningLeastSquares",
    "TruncatedSVDIdentifier", "choose_rank", "cross_validated_rank", "link_realisability",
    "ConsistentIdentifier", "row_scaling_of", "PAYLOAD_NOT_IDENTIFIABLE", "PayloadEstimate", "identify_parameters",
    "identify_records", "payload_estimate", "estimate_candidates", "IVResult", "identify_iv", "simulated_motion"]
