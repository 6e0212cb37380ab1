"""Fuzzed configs and design files (issue "Fault tolerance and bad input").

Random mutations of the example configs and of a saved design JSON -- wrong types,
missing keys, NaN, huge / negative numbers, wrong shapes, extra keys -- must end in
either a valid result or a :class:`StructCtlError` whose message names the field as a
quoted path (``config 'actuators[0].dof': ...``); never another exception.
"""
from __future__ import annotations

import copy
import json
import math
import re
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from structctl_ros.core.config import validate_config
from structctl_ros.core.scenario import build_scenario
from structctl_ros.core.errors import StructCtlError

from _paths import REPO

CONFIGS = ["two_mass.yaml", "ten_story_el_centro.yaml", "cantilever_beam_20.yaml", "yang_8_story.yaml"]
QUOTED = re.compile(r"'[^']+'")

REPLACEMENTS = st.sampled_from([
    None, True, "text", "", -1, 0, 1e308, -1e308, math.nan, math.inf, -math.inf, 10**12, -10**12,
    2.5, [], [1, 2], [[1.0, 2.0], [3.0]], {}, {"unexpected": 1}, [math.nan], [-1.0] * 3,
])
KINDS = st.sampled_from(["replace", "delete", "extra_key", "wrap_list", "negate", "scale_huge"])


def _paths(node, prefix=()):
    """Every (path) to a value in a nested dict/list."""
    out = []
    if isinstance(node, dict):
        for k, v in node.items():
            out.append(prefix + (k,))
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.append(prefix + (i,))
            out += _paths(v, prefix + (i,))
    return out


def _mutate(data, path, kind, replacement):
    data = copy.deepcopy(data)
    parent = data
    for key in path[:-1]:
        parent = parent[key]
    key = path[-1]
    value = parent[key]
    if kind == "replace":
        parent[key] = replacement
    elif kind == "delete":
        del parent[key]
    elif kind == "extra_key":
        target = value if isinstance(value, dict) else parent
        if isinstance(target, dict):
            target["zz_unknown_key"] = replacement
        else:
            parent[key] = replacement
    elif kind == "wrap_list":
        parent[key] = [value, value]
    elif kind == "negate":
        parent[key] = -value if isinstance(value, (int, float)) and not isinstance(value, bool) else replacement
    elif kind == "scale_huge":
        parent[key] = value * 1e200 if isinstance(value, (int, float)) and not isinstance(value, bool) \
            else replacement
    return data


def _check_error(exc: BaseException) -> None:
    assert isinstance(exc, StructCtlError), f"{type(exc).__name__}: {exc}"
    assert QUOTED.search(str(exc)), f"message names no quoted field: {exc}"


@pytest.mark.parametrize("name", CONFIGS)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow],
          derandomize=True)
@given(data=st.data())
def test_mutated_config_fails_cleanly(name, data):
    raw = yaml.safe_load((REPO / "config" / name).read_text())
    paths = _paths(raw)
    path = data.draw(st.sampled_from(paths), label="path")
    kind = data.draw(KINDS, label="kind")
    replacement = data.draw(REPLACEMENTS, label="replacement")
    mutated = _mutate(raw, path, kind, replacement)
    try:
        cfg = validate_config(mutated, base_dir=REPO / "config")
        build_scenario(cfg)
    except Exception as exc:  # noqa: BLE001 - the point of the test
        _check_error(exc)


@pytest.fixture(scope="module")
def design_json(tmp_path_factory):
    from structctl_ros.core.control.from_scenario import design_for_scenario
    from structctl_ros.core.scenario import load_scenario
    from structctl_ros.core.control.artifact import save_design

    path = save_design(design_for_scenario(load_scenario(REPO / "config" / "two_mass.yaml")),
                       tmp_path_factory.mktemp("design") / "design.json")
    return json.loads(Path(path).read_text())


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                    HealthCheck.function_scoped_fixture],
          derandomize=True)
@given(data=st.data())
def test_mutated_design_fails_cleanly(design_json, tmp_path_factory, data):
    from structctl_ros.core.control.artifact import load_design

    path = data.draw(st.sampled_from(_paths(design_json)), label="path")
    kind = data.draw(KINDS, label="kind")
    replacement = data.draw(REPLACEMENTS, label="replacement")
    mutated = _mutate(design_json, path, kind, replacement)
    out = tmp_path_factory.mktemp("fuzz") / "design.json"
    out.write_text(json.dumps(mutated, allow_nan=True))
    try:
        load_design(out)
    except Exception as exc:  # noqa: BLE001
        _check_error(exc)


def test_the_fuzzer_can_fail():
    """The checker rejects a non-StructCtlError and an error without a quoted field."""
    with pytest.raises(AssertionError):
        _check_error(ValueError("boom"))
    with pytest.raises(AssertionError):
        _check_error(StructCtlError("no field named"))
    _check_error(StructCtlError("config 'a.b': bad"))
