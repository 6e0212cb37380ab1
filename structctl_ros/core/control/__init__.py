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
design          the Design artifact, JSON save/load, ``design_from_model``
runtime         estimators and control laws used by the nodes and the simulator
"""
from __future__ import annotations

from .lqr import dlqr, lqr, modal_lqr, reduced_lqr
from .observer import luenberger
from .pole_placement import place

__all__ = ["lqr", "dlqr", "modal_lqr", "reduced_lqr", "place", "luenberger"]
