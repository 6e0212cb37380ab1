"""Sampled simulation under the one sampling convention (docs/ARCHITECTURE.md).

Modules
-------
plants              ``PlantStepper``, ``DiscretePlant`` (sampled linear plant), ``simulate_open_loop``
controller_runtime  ``ControllerRuntime``: estimator + law + saturation, one step per sample
                    (the offline loop, ``bag rerun`` and the estimator / controller nodes)
closed_loop         ``simulate_closed_loop``: the offline reference of the live node loop

The names are also available from this package; they are imported on first use, so that
``core.scenario`` (which needs only the plants) does not import the control package.
"""
from __future__ import annotations

from importlib import import_module

__all__ = ["PlantStepper", "DiscretePlant", "simulate_open_loop", "ControllerRuntime",
           "ClosedLoopResult", "simulate_closed_loop", "physical_displacement"]

_HOME = {"PlantStepper": "plants", "DiscretePlant": "plants", "simulate_open_loop": "plants",
         "ControllerRuntime": "controller_runtime", "ClosedLoopResult": "closed_loop",
         "simulate_closed_loop": "closed_loop", "physical_displacement": "closed_loop"}


def __getattr__(name: str):
    if name not in _HOME:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f"{__name__}.{_HOME[name]}"), name)
