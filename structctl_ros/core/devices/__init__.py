"""Structural control devices: the Bouc-Wen MR damper with clipped-optimal control, and
passive tuned mass dampers."""
from .mr_damper import BoucWenParameters, MRDamper, MRDamperState, clipped_optimal_voltage
from .tmd import TunedMassDamper, add_tmd, den_hartog_tuning

__all__ = ["BoucWenParameters", "MRDamper", "MRDamperState", "clipped_optimal_voltage", "TunedMassDamper",
           "add_tmd", "den_hartog_tuning"]
