"""The benchmarks' platform floors: short runs of the floor code paths, record structure and
arithmetic (``ratio_to_floor = value / floor_value``, ``floor_met``), the floor table of
SUMMARY.md and the README table generator. Never a timing threshold: the figures of these
runs are whatever the machine gives; only their bookkeeping is checked.
"""
from __future__ import annotations

import json

import pytest

from bench import common

FLOOR_FIELDS = ("floor", "floor_value", "ratio_to_floor", "floor_target", "floor_met")


def _check_floor_arithmetic(rec: dict) -> None:
    for field in FLOOR_FIELDS:
        assert field in rec, field
    value, floor, target = rec["value"], rec["floor_value"], rec["floor_target"]
    if value is not None and floor is not None and floor > 0:
        assert rec["ratio_to_floor"] == pytest.approx(value / floor, rel=1e-15)
        if target is not None:
            assert rec["floor_met"] is (value / floor <= target)
    else:
        assert rec["ratio_to_floor"] is None
    if target is None or value is None or floor is None:
        assert rec["floor_met"] is None
    elif floor == 0:
        assert rec["floor_met"] is (value == 0)


# --------------------------------------------------------------------------- figure()

def test_figure_floor_fields_ratio_and_verdict():
    met = common.figure("x", "c", 0.75, "s", 1.0, baseline="b", floor="f", floor_value=0.5, floor_target=1.5)
    assert met["ratio_to_floor"] == 1.5 and met["floor_met"] is True          # at the target: met
    missed = common.figure("x", "c", 0.8, "s", 1.0, baseline="b", floor="f", floor_value=0.5, floor_target=1.5)
    assert missed["ratio_to_floor"] == pytest.approx(1.6) and missed["floor_met"] is False
    untargeted = common.figure("x", "c", 0.8, "s", None, baseline="b", floor="f", floor_value=0.4)
    assert untargeted["ratio_to_floor"] == pytest.approx(2.0) and untargeted["floor_met"] is None
    none = common.figure("x", "c", 0.8, "s", 1.0, baseline="b")
    assert all(none[f] is None for f in FLOOR_FIELDS)
    # a floor of zero admits only zero (the ratio is undefined)
    zero = common.figure("x", "c", 0.0, "1", None, baseline="b", floor="f", floor_value=0.0, floor_target=1.2)
    above = common.figure("x", "c", 1e-3, "1", None, baseline="b", floor="f", floor_value=0.0, floor_target=1.2)
    assert zero["ratio_to_floor"] is None and zero["floor_met"] is True
    assert above["ratio_to_floor"] is None and above["floor_met"] is False
    for rec in (met, missed, untargeted, none, zero, above):
        _check_floor_arithmetic(rec)


# --------------------------------------------------------------------------- P1: two-hop ping-pong

@pytest.mark.ros
@pytest.mark.parametrize("priority", [0, 50])
def test_pingpong_floor_feeds_composed_p1_records(ros_domain, priority):
    from bench import p1_latency
    from bench.pingpong_floor import run_pingpong

    floor = run_pingpong(1000.0, 0.4, (2, 1), realtime_priority=priority, warmup_s=0.1)
    assert floor["pings"] == 400 and floor["samples"] == 300 and floor["warmup_samples"] == 100
    assert 0 < floor["answered"] <= floor["samples"] and floor["hops"] == 2
    assert floor["period_s_count"] == 400 and floor["realtime_priority"] == priority
    assert floor["scheduling_error"] is None or "SCHED_FIFO" in floor["scheduling_error"]
    assert (0 < floor["latency_s_p50"] <= floor["latency_s_p99"] <= floor["latency_s_max"]
            <= floor["latency_s_max_with_warmup"])

    ours = {"latency_s_p50": 2.0 * floor["latency_s_p50"], "latency_s_p99": 1.5 * floor["latency_s_p99"],
            "latency_s_max": 3.0 * floor["latency_s_max"], "samples": 500, "answered": 500}
    relay = {k: 2 * v for k, v in ours.items()}
    label = " composed rt" if priority else " composed"
    recs = p1_latency.records(1000, ours, relay, {"healthy": True}, label=label, priority=priority, floor=floor)
    assert [r["name"] for r in recs] == ["latency_p50", "latency_p99", "latency_max"]
    for rec, stat in zip(recs, ("p50", "p99", "max")):
        _check_floor_arithmetic(rec)
        assert rec["floor"] == p1_latency.FLOOR and rec["composed"] is True and rec["floor_status"] == "ok"
        assert rec["floor_value"] == floor[f"latency_s_{stat}"]
        assert rec["floor_target"] == {"p50": 1.5, "p99": 2.0, "max": None}[stat]
    assert [r["floor_met"] for r in recs] == [False, True, None]   # 2x > 1.5x; 1.5x <= 2x; no target

    separate = p1_latency.records(1000, ours, relay, {}, label="", priority=priority)
    for rec in separate:
        _check_floor_arithmetic(rec)
        assert rec["floor"] is None and rec["composed"] is False and rec["floor_status"].startswith("none")


# --------------------------------------------------------------------------- P2: bare tick loop

def test_tick_floor_feeds_p2_records():
    from bench import p2_deadline
    from bench.tick_floor import run_floor

    floor = run_floor(1000.0, 0.3)
    assert floor["period_s_count"] == 300 and 0 <= floor["deadline_misses"] <= 300
    floor_rec = p2_deadline.floor_record(1000.0, 0.3, 0, floor)
    assert floor_rec["value"] == floor["deadline_misses"] / 300 and floor_rec["floor"] is None

    ours = {"plant": {"period_s_count": 300, "deadline_misses": 3}, "summary": {"healthy": True}}
    relay = {"period_s_count": 300, "deadline_misses": 6}
    rec = p2_deadline.record(1000.0, 0.3, "", ours, relay, 0, floor=floor)
    _check_floor_arithmetic(rec)
    assert rec["floor"] == p2_deadline.FLOOR and rec["floor_target"] == 1.2 and rec["variant"] == "time-shared"
    assert rec["value"] == 0.01 and rec["floor_value"] == floor["deadline_misses"] / 300
    assert rec["floor_ticks"] == 300 and rec["floor_deadline_misses"] == floor["deadline_misses"]

    # the same bookkeeping on fixed counts: 3 misses against a floor of 2 is 1.5x (> 1.2x)
    fixed = p2_deadline.record(1000.0, 0.3, " rt", ours, relay, 50,
                               floor={"period_s_count": 300, "deadline_misses": 2})
    assert fixed["ratio_to_floor"] == pytest.approx(1.5) and fixed["floor_met"] is False
    assert fixed["variant"] == "rt"


# --------------------------------------------------------------------------- P5: offline core loop

def test_offline_floor_feeds_p5_record(tmp_path):
    from bench import p5_lockstep_rtf as p5
    from structctl_ros.core.control.from_scenario import design_for_scenario as design_for
    from structctl_ros.core.scenario import load_scenario
    from structctl_ros.core.control import save_design

    config = p5.beam_config(tmp_path, 10, 0.3)
    design_path = save_design(design_for(load_scenario(config)), tmp_path / "design.json")
    floor_s = p5.offline_time_per_sample(config, design_path, 300, repeats=1)
    assert floor_s > 0

    ours = {"summary": {"healthy": True}, "plant": {"lockstep_timeouts": 0, "latency_s_p50": 1e-4}}
    rec = p5.record(20, 300, 2.5, {"rtf": 2.0}, floor_s, ours=ours)
    _check_floor_arithmetic(rec)
    assert rec["floor"] == p5.FLOOR and rec["floor_target"] is None and rec["floor_value"] == floor_s
    assert rec["value"] == pytest.approx(1e-3 / 2.5) and rec["samples_per_s"] == pytest.approx(2500.0)
    assert rec["floor_rtf"] == pytest.approx(1e-3 / floor_s) == rec["offline_rtf"]
    assert rec["floor_samples_per_s"] == pytest.approx(1.0 / floor_s)
    assert rec["limit"] == 0.5e-3 and rec["limit_met"] is True        # 0.4 ms per sample < 0.5 ms
    assert rec["ratio"] == pytest.approx(2.5 / 2.0)                   # relay / ours per sample
    slow = p5.record(20, 300, 1.5, {"rtf": 2.0}, floor_s, ours=ours)
    assert slow["limit_met"] is False                                 # 0.67 ms per sample


# --------------------------------------------------------------------------- P4 modal variant, P3 targets

def test_p4_modal_variant_measured_when_offered_and_skipped_otherwise(monkeypatch):
    from bench import p4_estimator_step as p4
    from structctl_ros.core.control import runtime

    for name in p4.MODAL_ESTIMATORS:
        monkeypatch.delattr(runtime, name, raising=False)
    assert p4.modal_estimator_class() is None
    skipped = p4.skipped_modal_record(2000)
    assert skipped["value"] is None and skipped["baseline_status"] == "skipped"
    assert skipped["limit"] == 50e-6 and skipped["limit_met"] is None

    class SameFilter(runtime.DiscreteKalmanEstimator):
        """Stands in for a modal estimator: the same filter, so the estimates must agree."""

    monkeypatch.setattr(runtime, p4.MODAL_ESTIMATORS[0], SameFilter, raising=False)
    assert p4.modal_estimator_class() is SameFilter
    recs = p4._case(10, 50, SameFilter)
    modal = [r for r in recs if r.get("variant") == "modal"]
    assert len(modal) == 1 and modal[0]["baseline_status"] == "ok" and modal[0]["estimates_equal"] is True
    assert modal[0]["value"] > 0 and modal[0]["limit"] is None        # the limit is set at n = 2000 only


def test_p3_design_targets_on_small_models(tmp_path):
    """The record bookkeeping on a config directory of two small models (the shipped 3753-DOF
    truss takes minutes to design with every mode verified: that figure is ``make bench``'s)."""
    import shutil

    from bench import design_targets
    from structctl_ros.core.scenario import load_scenario

    configs = tmp_path / "config"
    configs.mkdir()
    for name in ("two_mass.yaml", "cantilever_beam_20.yaml"):
        shutil.copy(design_targets.CONFIG_DIR / name, configs / name)
    (configs / "not_a_scenario.yaml").write_text("just: text\n")
    path, n_dof = design_targets.largest_config(configs)
    assert path.name == "cantilever_beam_20.yaml"
    structure = load_scenario(path).structure
    assert n_dof == structure.n_dof and n_dof > load_scenario(configs / "two_mass.yaml").structure.n_dof

    config_rec, small_gain_rec, beam_rec = design_targets.records(tmp_path, beam_elements=50, config_dir=configs)
    assert config_rec["n_dof"] == structure.n_dof == small_gain_rec["n_dof"]
    # a beam verified on all its modes keeps them all: nothing is left to the small-gain bound
    assert small_gain_rec["kept_modes"] == small_gain_rec["elastic_modes"] and small_gain_rec["small_gain_product"] == 0.0
    # every mode of the structure, but the rigid-body modes of a free-free one (zero frequency,
    # left out of the verification model where the actuators cannot reach them)
    rigid = getattr(structure, "rigid_body_shapes", None)
    n_rigid = 0 if rigid is None else int(rigid.shape[1])
    assert int(config_rec["verified_modes"]) == config_rec["n_dof"] - n_rigid, (config_rec, n_rigid)
    assert beam_rec["n_dof"] == 100 and beam_rec["ours_verified_modes"] == 100
    for rec in (config_rec, beam_rec):
        assert rec["name"] == "design_verify_time" and rec["ours_stable"] is True
        assert rec["value"] > 0 and rec["limit"] == 10.0 and rec["limit_met"] is (rec["value"] < 10.0)
        assert rec["baseline_value"] is None and rec["baseline_status"] == "none"


def test_p3_dense_check_past_its_cap_is_reported_not_waited_for(tmp_path):
    from bench import design_targets

    rec = design_targets.config_record(design_targets.CONFIG_DIR / "two_mass.yaml", tmp_path, cap_s=0.0)
    assert rec["value"] is None and rec["limit_met"] is None and rec["ours_stable"] is False
    assert rec["ours_error"].startswith("timeout: the design with every mode verified did not finish within 0 s")


# --------------------------------------------------------------------------- SUMMARY.md and README table

def _p1_doc() -> list[dict]:
    recs = []
    for composed, prio in ((False, 0), (False, 50), (True, 0), (True, 50)):
        label = (" composed" if composed else "") + (" rt" if prio else "")
        for stat, value, floor in (("p50", 0.6e-3, 0.4e-3), ("p99", 1.2e-3, 0.5e-3)):
            kw = {"floor": "ping-pong", "floor_value": floor, "floor_target": {"p50": 1.5, "p99": 2.0}[stat]}
            recs.append(common.figure(f"latency_{stat}", f"1000 Hz{label}", value, "s", 2 * value,
                                      baseline="relay", rate_hz=1000, realtime_priority=prio, composed=composed,
                                      **(kw if composed else {})))
    return recs


def _p2_doc() -> list[dict]:
    return [common.figure("deadline_miss_fraction", f"1000 Hz, 60 s{label}", 0.003, "1", 0.006,
                          baseline="relay", floor="tick loop", floor_value=0.002, floor_target=1.2,
                          rate_hz=1000, duration_s=60.0, realtime_priority=50 if label else 0,
                          variant=label.strip() or "time-shared")
            for label in ("", " rt", " composed rt", " no supervisor rt")]


def test_summary_has_a_floor_table(tmp_path):
    common.write_results("p1_latency", _p1_doc(), smoke=False, results_dir=tmp_path)
    text = common.write_summary(tmp_path).read_text()
    assert "| benchmark | case | ours | baseline | ratio | target (ratio) | met | absolute target | met |" in text
    floor_part = text.split("## Against the platform floor", 1)[1]
    rows = [line for line in floor_part.splitlines() if line.startswith("| p1_latency")]
    assert len(rows) == 4                                              # composed records only
    assert "| latency_p50: 1000 Hz composed rt | 0.0006 s | ping-pong | 0.0004 s | 1.5x | <= 1.5x | yes |" in floor_part
    assert "| latency_p99: 1000 Hz composed | 0.0012 s | ping-pong | 0.0005 s | 2.4x | <= 2x | no |" in floor_part



def test_summary_says_why_a_figure_is_missing(tmp_path):
    rec = common.figure("design_verify_time", "big model", None, "s", None, baseline="none", limit=10.0,
                        ours_error="timeout: did not finish within 600 s (why)")
    common.write_results("design_targets", [rec], smoke=False, results_dir=tmp_path)
    assert ": big model | - (timeout: did not finish within 600 s) | - |" in common.write_summary(tmp_path).read_text()


def test_summary_leaves_out_files_of_other_formats(tmp_path):
    import json
    common.write_results("p1_latency", _p1_doc(), smoke=False, results_dir=tmp_path)
    (tmp_path / "multihost.json").write_text(json.dumps({"lockstep_no_loss": {"lost": 0}}))
    text = common.write_summary(tmp_path).read_text()
    header = text.split("| benchmark |", 1)[0]
    assert "`p1_latency`" in header and "None" not in header and "multihost" not in header

def test_readme_table_regenerates_and_checks(tmp_path, capsys):
    from bench import readme_table

    results = tmp_path / "results"
    common.write_results("p1_latency", _p1_doc(), smoke=False, results_dir=results)
    common.write_results("p2_deadline", _p2_doc(), smoke=False, results_dir=results)
    readme = tmp_path / "README.md"
    outside = "# Title\n\nintro\n\n"
    readme.write_text(f"{outside}{readme_table.START}\nstale table\n{readme_table.END}\n\nrest\n")
    args = ["--readme", str(readme), "--results-dir", str(results)]
    assert readme_table.main(["--check", *args]) == 1                  # stale: differs
    assert readme_table.main(args) == 0
    text = readme.read_text()
    assert text.startswith(outside + readme_table.START + "\n") and text.endswith(readme_table.END + "\n\nrest\n")
    assert readme_table.main(["--check", *args]) == 0                  # regenerated: equal
    assert "| `--composed --realtime-priority 50` | 0.6 ms | 1.2 ms | 1.2 / 2.4 ms | 0.4 / 0.5 ms " \
           "| 1.50x / 2.40x | yes / no |" in text
    assert "| time-shared | 0.6 ms | 1.2 ms | 1.2 / 2.4 ms | - | - | - |" in text
    assert "| `--no-supervisor --realtime-priority 50` | 0.3 % | 0.6 % | 0.2 % | 1.50x | no |" in text
    assert "Smoke run" not in text
    json_path = results / "p2_deadline.json"
    doc = json.loads(json_path.read_text())
    doc["records"][0]["value"] = 0.004
    json_path.write_text(json.dumps(doc))
    capsys.readouterr()
    assert readme_table.main(["--check", *args]) == 1                  # results changed
    assert "+| time-shared | 0.4 %" in capsys.readouterr().out
    readme.write_text("no markers\n")
    assert readme_table.main(["--check", *args]) == 2

