"""Scenario -> Design: the one place a scenario's ``controller`` / ``estimator`` sections
become a :class:`~structctl_ros.core.control.design.Design`.

``core.scenario.design_arguments`` maps the configuration onto the keyword arguments of
:func:`~structctl_ros.core.control.design.design_from_model` (and builds the modal
verification model); this module only joins the two, so ``structctl design``,
``structctl run``, the launch file, the fault drills and the tests all design alike.
"""
from __future__ import annotations

from ..scenario import design_arguments
from .design import Design, design_from_model

__all__ = ["design_for_scenario"]


def design_for_scenario(scenario, **overrides) -> Design:
    """Design the scenario's ``controller`` / ``estimator`` sections.

    Parameters
    ----------
    scenario : Scenario
    **overrides
        Keyword arguments of ``design_from_model`` replacing the ones from the config
        (e.g. ``allow_unstable=True``, ``control_weight=1.0``, ``estimator="discrete_kalman"``);
        applied by ``design_arguments`` before its joint noise normalization.

    Returns
    -------
    Design

    Raises
    ------
    ConfigError
        ``controller.method: none`` or out-of-range mode numbers (``design_arguments``).
    DesignError
        A failed or unstable design (``design_from_model``).
    """
    plant, kwargs = design_arguments(scenario, **overrides)
    return design_from_model(plant, **kwargs)
