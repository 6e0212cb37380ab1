"""Evaluating designs the way the field publishes them: benchmark criteria (Ohtori et al.
2004), elastic response spectra, and scaled / synthetic record sets."""
from .criteria import CRITERIA_NAMES, Criteria, ResponseHistory, absolute_acceleration, evaluate, worst_case
from .ensembles import (Ensemble, RecordSpec, SyntheticEnsembleSpec, parse_records, parse_synthetic,
                        resolve_records, synthetic_ensemble)
from .spectra import ResponseSpectrum, response_spectrum, spectral_acceleration

__all__ = ["CRITERIA_NAMES", "Criteria", "ResponseHistory", "absolute_acceleration", "evaluate", "worst_case",
           "Ensemble", "RecordSpec", "SyntheticEnsembleSpec", "parse_records", "parse_synthetic",
           "resolve_records", "synthetic_ensemble", "ResponseSpectrum", "response_spectrum",
           "spectral_acceleration"]
