"""P3's absolute target: design + full-model verification in < 10 s for 10 000 DOF.

Three figures ``design_verify_time`` (no baseline: an absolute target, ``limit`` = 10 s):

* the largest shipped model: the scenario in ``config/`` whose structure has the most DOFs,
  designed by ``design_for_scenario`` (its own ``controller`` / ``estimator`` sections) with
  ``controller.verify_modes`` = all its DOFs, so that the closed loop (controller +
  estimator) is verified on every mode of the structure, in a child process stopped after
  ``DENSE_CAP_S``; loading the scenario (model, discretization) is timed separately
  (``model_build_s``);
* the same model with its residual modes bounded by small gain (:mod:`bench.small_gain`);
* a cantilever of ``n_el`` elements (10 000 DOF: 5000 elements) built here with
  :func:`bench.p3_design_scale.plant`, designed and verified by
  :func:`bench.p3_design_scale.our_design` (modal analysis, modal LQR on 10 modes,
  verification on the lowest 100 modes plus the proportional-damping certificate for all
  the modes beyond: the whole model); FE assembly is timed separately.

Each timed call follows an untimed warm-up on a small model (first-call costs): the
shipped config as it is (its own ``verify_modes``), the beam with 4 elements.
"""
from __future__ import annotations

import argparse
import multiprocessing
import queue
import sys
import tempfile
import time
from pathlib import Path

import yaml

from .common import REPO, RESULTS_DIR, figure, time_once, write_results, write_summary

CONFIG_DIR = REPO / "config"
LIMIT_S = 10.0
TARGET_DOF = 10_000
BEAM_MODES = 10
NO_BASELINE = "none: absolute target (< 10 s for 10 000 DOF)"
#: wall-time cap of the dense check of every mode (s): on the 3753-DOF truss each eigenvalue
#: problem of the 7518-state loop takes minutes, and the design needs dozens
DENSE_CAP_S = 600.0


def largest_config(config_dir: Path = CONFIG_DIR) -> tuple[Path, int]:
    """``(path, n_dof)`` of the structural scenario in ``config_dir`` with the most DOFs
    (the first by file name on a tie); files of other schemas (Lagrangian models) are skipped.

    Raises
    ------
    FileNotFoundError
        No structural scenario in ``config_dir``.
    """
    from structctl_ros.core.scenario import load_scenario
    from structctl_ros.core.errors import ConfigError

    best: tuple[Path, int] | None = None
    for path in sorted(Path(config_dir).glob("*.yaml")):
        try:
            sc = load_scenario(path)
        except ConfigError:
            continue
        n_dof = int(sc.structure.n_dof)
        if best is None or n_dof > best[1]:
            best = (path, n_dof)
    if best is None:
        raise FileNotFoundError(f"no structural scenario in {config_dir}")
    return best


def _dense_worker(shipped: str, full: str, out) -> None:
    """Child of :func:`config_record`: warm up on the shipped config, then time the full one."""
    from structctl_ros.core.control.from_scenario import design_for_scenario as design_for
    from structctl_ros.core.errors import DesignError
    from structctl_ros.core.scenario import load_scenario

    try:
        design_for(load_scenario(shipped))  # warm-up (the shipped config): imports and first-call costs
        sc = load_scenario(full)
        design_s, design = time_once(lambda: design_for(sc))
    except DesignError as exc:
        out.put({"error": str(exc)[:500]})
        return
    meta = dict(design.metadata or {})
    out.put({"design_s": design_s, "stability": design.stability, "verification": meta.get("verification"),
             "full_model_modes": meta.get("full_model_modes")})


def config_record(path: Path, tmpdir: Path, *, cap_s: float = DENSE_CAP_S) -> dict:
    """``design_verify_time`` of ``path`` with every mode of its structure verified, in a child
    process stopped after ``cap_s`` (then ``value`` is None and ``ours_error`` says so)."""
    from structctl_ros.core.scenario import load_scenario

    from .live_chain import scenario_file

    n_dof = int(load_scenario(path).structure.n_dof)
    ctrl = dict(yaml.safe_load(Path(path).read_text())["controller"], verify_modes=n_dof)
    full = scenario_file(Path(tmpdir), base=Path(path), name=f"{Path(path).stem}_full_verify", controller=ctrl)
    build_s, _ = time_once(lambda: load_scenario(full))
    ctx = multiprocessing.get_context("spawn")
    out = ctx.Queue()
    child = ctx.Process(target=_dense_worker, args=(str(path), str(full), out), daemon=True)
    child.start()
    try:
        res = out.get(timeout=cap_s)
    except queue.Empty:
        res = {"error": f"timeout: the design with every mode verified did not finish within {cap_s:g} s "
                        "(one eigenvalue problem of the whole sampled loop per check and per delay its margin "
                        "scan visits)"}
    finally:
        if child.is_alive():
            child.kill()
        child.join()
    rel = Path(path).resolve()
    rel = rel.relative_to(REPO) if rel.is_relative_to(REPO) else rel
    return figure("design_verify_time", f"largest shipped model {rel} ({n_dof} DOF), all {n_dof} modes verified",
                  res.get("design_s"), "s", None, baseline=NO_BASELINE, limit=LIMIT_S, baseline_status="none",
                  n_dof=n_dof, config=str(rel), model_build_s=build_s, cap_s=cap_s,
                  ours_stable=res.get("stability") == "stable", verdict=res.get("stability"),
                  verification=res.get("verification"), verified_modes=res.get("full_model_modes"),
                  ours_error=res.get("error"))


def beam_record(n_el: int, *, r: int = BEAM_MODES) -> dict:
    """``design_verify_time`` of the P3 cantilever with ``n_el`` elements (2 n_el DOF)."""
    from .p3_design_scale import our_design, plant

    warm = plant(4)
    our_design(warm[0], warm[1], warm[2], warm[3], 2, "lqr")  # warm-up: first-call costs
    build_s, (model, acts, sens, rayleigh) = time_once(lambda: plant(n_el))
    design_s, ours = time_once(lambda: our_design(model, acts, sens, rayleigh, r, "lqr"))
    return figure("design_verify_time",
                  f"cantilever n_el={n_el} ({model.n_dof} DOF), lqr r={r}, lowest {ours['n_verified']} modes "
                  f"verified + damping certificate beyond", design_s, "s", None, baseline=NO_BASELINE,
                  limit=LIMIT_S, baseline_status="none", n_dof=model.n_dof, model_build_s=build_s,
                  ours_stable=ours["stable"], ours_max_re_verified=ours["max_re"],
                  ours_verified_modes=ours["n_verified"], ours_certificate_beyond=ours["certificate"],
                  ours_error=ours.get("error"))


def records(tmpdir: Path, *, beam_elements: int = TARGET_DOF // 2, config_dir: Path = CONFIG_DIR,
            dense_cap_s: float = DENSE_CAP_S) -> list[dict]:
    """The ``design_verify_time`` records: the largest config (every mode in the dense check;
    every mode, the residual ones by small gain: :mod:`bench.small_gain`), then the beam."""
    from . import small_gain

    path, _ = largest_config(config_dir)
    return [config_record(path, tmpdir, cap_s=dense_cap_s), small_gain.record(path, tmpdir), beam_record(beam_elements)]


def main(argv: list[str] | None = None) -> int:
    """``python -m bench.design_targets``: the three records alone (they are also part of P3's
    full run), into ``bench/results/design_targets.json`` and ``SUMMARY.md``."""
    ap = argparse.ArgumentParser(prog="python -m bench.design_targets", description=__doc__.splitlines()[0])
    ap.add_argument("--results-dir", type=Path, default=RESULTS_DIR)
    ap.add_argument("--dense-cap-s", type=float, default=DENSE_CAP_S,
                    help=f"stop the dense check of every mode after this many seconds (default {DENSE_CAP_S:g})")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="p3_targets_") as tmp:
        recs = records(Path(tmp), dense_cap_s=args.dense_cap_s)
    for rec in recs:
        print(f"{rec['case']}: {rec['value']} s (model build {rec.get('model_build_s')} s), "
              f"stable {rec.get('ours_stable')}, error {rec.get('ours_error')}", flush=True)
    path = write_results("design_targets", recs, smoke=False, extra={"wall_s": time.perf_counter() - t0},
                         results_dir=args.results_dir)
    print(f"-> {path}; summary -> {write_summary(args.results_dir)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
