"""Control design for flexible structures (Meirovitch, *Dynamics and Control of Structures*).

Submodules
----------
pole_placement  state feedback by pole allocation
lqr             continuous / discrete / reduced (modal) LQR with full-model verification
observer        Luenberger observers
kalman          Kalman-Bucy, time-varying covariance, discrete Kalman (filterpy)
output_feedback direct (collocated) output feedback
modal_control   IMSC closed form, modal forces -> actuator forces, modal filters
spillover       reduced-order controller + observer on the full modal model
design          the Design, ``design_from_model``
artifact        JSON save/load of the design, ``check_compatible`` with a scenario
registry        the estimators and control laws by name
from_scenario   ``design_for_scenario``: Scenario -> Design
runtime         estimators and control laws used by the nodes and the simulator
"""
from __future__ import annotations

from .artifact import load_design, save_design
from .design import Design, design_from_model
from .kalman import discrete_kalman, filterpy_filter, kalman_bucy, kalman_bucy_covariance
from .lqr import dlqr, lqr, modal_lqr, reduced_lqr
from .modal_control import imsc, imsc_gains, modal_filter_matrix, modal_to_physical_gain
from .observer import luenberger
from .output_feedback import collocated_feedback, output_feedback
from .pole_placement import place
from .registry import build_estimator, build_law
from .runtime import DiscreteKalmanEstimator, KalmanBucyEstimator, OutputFeedbackLaw, Saturation, StateFeedbackLaw
from .spillover import sampled_spillover_analysis, spillover_analysis

__all__ = ["lqr", "dlqr", "modal_lqr", "reduced_lqr", "place", "luenberger", "kalman_bucy",
           "kalman_bucy_covariance", "discrete_kalman", "filterpy_filter", "output_feedback",
           "collocated_feedback", "imsc", "imsc_gains", "modal_filter_matrix",
           "modal_to_physical_gain", "spillover_analysis", "sampled_spillover_analysis", "Design",
           "design_from_model", "save_design", "load_design", "KalmanBucyEstimator",
           "DiscreteKalmanEstimator", "StateFeedbackLaw", "OutputFeedbackLaw", "Saturation",
           "build_estimator", "build_law"]
