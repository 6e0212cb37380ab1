"""The writers' readiness counts are the readers of their topics, as the composition wires them.

A writer of a volatile topic waits for ``min_output_subscribers`` matched readers before the
run starts. Counted short, the run may start before the recorder has matched and the bag
misses the first messages; counted long, the run never starts.
"""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from structctl_ros.suite.composition import ANY_NAMESPACE, NODES, supervisor_params, write_params
from structctl_ros.suite.security import policy_for

from _paths import REPO


def _params(tmp_path: Path, *, supervised: bool, bag: bool, reads_command: bool) -> dict:
    path = write_params(tmp_path / "params.yaml", config=REPO / "config/two_mass.yaml", design=tmp_path / "d.json",
                        run_dir=tmp_path, law="lqr", lockstep=True, duration_s=1.0, nodes=list(NODES),
                        bag_dir=str(tmp_path / "bag") if bag else None,
                        supervisor=supervisor_params(0.001) if supervised else None,
                        estimator_reads_command=reads_command)
    return {k[len(ANY_NAMESPACE):]: v["ros__parameters"] for k, v in yaml.safe_load(path.read_text()).items()}


@pytest.mark.parametrize("reads_command", [False, True])
def test_command_writer_waits_for_every_node_that_subscribes_to_command(tmp_path, reads_command):
    """Against the security policy's data flow of the same suite (supervised, recorded)."""
    params = _params(tmp_path, supervised=True, bag=True, reads_command=reads_command)
    policy = policy_for(estimator=True, law_signals=("state",), estimator_reads_command=reads_command)
    # a node and its hidden hot-loop companion (``_<node>_rt``, which holds its data readers) are one reader
    readers = {p.node.removeprefix("_").removesuffix("_rt") for e in policy.enclaves
               if e.process not in ("composed", "run") for p in e.profiles if "/command" in p.subscribe}
    assert {"plant_sim", "supervisor", "recorder"} <= readers
    assert ("estimator" in readers) is reads_command
    assert params["controller"]["min_output_subscribers"] == len(readers)


@pytest.mark.parametrize("supervised,bag,expected", [(True, True, 3), (True, False, 2), (False, True, 2),
                                                     (False, False, 1)])
def test_command_readers_by_suite_shape(tmp_path, supervised, bag, expected):
    params = _params(tmp_path, supervised=supervised, bag=bag, reads_command=False)
    assert params["controller"]["min_output_subscribers"] == expected


def test_estimate_writer_waits_for_the_controller_recorder_and_the_supervisors_watch(tmp_path):
    params = _params(tmp_path, supervised=True, bag=True, reads_command=False)
    policy = policy_for(estimator=True, law_signals=("state",))
    readers = {p.node.removeprefix("_").removesuffix("_rt") for e in policy.enclaves
               if e.process not in ("composed", "run") for p in e.profiles if "/estimate" in p.subscribe}
    assert readers == {"controller", "supervisor", "recorder"}
    assert params["estimator"]["min_output_subscribers"] == len(readers)


def test_a_supervisor_that_does_not_watch_the_estimate_is_not_waited_for(tmp_path):
    path = write_params(tmp_path / "params.yaml", config=REPO / "config/two_mass.yaml", design=tmp_path / "d.json",
                        run_dir=tmp_path, law="lqr", lockstep=True, duration_s=1.0, nodes=list(NODES),
                        bag_dir=str(tmp_path / "bag"),
                        supervisor=supervisor_params(0.001) | {"watch_topics": "sensors,command"})
    params = {k[len(ANY_NAMESPACE):]: v["ros__parameters"] for k, v in yaml.safe_load(path.read_text()).items()}
    assert params["estimator"]["min_output_subscribers"] == 2          # the controller and the recorder
    assert params["controller"]["min_output_subscribers"] == 3         # plant, recorder, supervisor
