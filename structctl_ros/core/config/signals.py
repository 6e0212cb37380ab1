"""Checks of the ``disturbance`` entries: ground-motion records and force locations."""
from __future__ import annotations

from ..errors import ConfigError, describe
from .schema import index, join
from .sections import BUILTIN_RECORDS, STOCHASTIC_KEYS, STOCHASTIC_RECORDS
from .structure import check_location, check_unique

__all__ = ["check_disturbances"]


def check_disturbances(items: list, n: int, s: dict, sim: dict) -> list:
    """The schema-checked ``disturbance`` list checked against the structure (``n`` DOFs) and
    the simulation: ``type: none`` entries dropped, names assigned (``ground``, ``<type><i>``)."""
    out = []
    for i, d in enumerate(items):
        path = index("disturbance", i) if len(items) > 1 else "disturbance"
        if d["type"] == "none":
            continue
        if d["type"] == "ground_motion":
            _check_record(d, path)
        else:
            check_location(d, path, n, s)
        if d["start_s"] >= sim["duration_s"]:
            raise ConfigError(join(path, "start_s"), f"{d['start_s']:g} is outside 0..{sim['duration_s']:g} s "
                                                     "(simulation.duration_s)")
        if d.get("name") is None:
            d["name"] = "ground" if d["type"] == "ground_motion" else f"{d['type']}{i}"
        out.append(d)
    check_unique([d["name"] for d in out], "disturbance")
    return out


def _check_record(d: dict, path: str) -> None:
    rec = d["record"]
    if rec in STOCHASTIC_RECORDS:
        if rec == "kanai_tajimi":
            for key in ("omega_f_rad_s", "zeta_f"):
                if d[key] is not None:
                    raise ConfigError(join(path, key), "only used with record clough_penzien")
        return
    if rec not in BUILTIN_RECORDS and not rec.lower().endswith(".at2"):
        raise ConfigError(join(path, "record"), f"{describe(rec)} is not one of "
                                                f"{', '.join(BUILTIN_RECORDS + STOCHASTIC_RECORDS)} "
                                                "or a path to a PEER .AT2 file")
    for key in STOCHASTIC_KEYS:
        if d[key] is not None:
            raise ConfigError(join(path, key), f"only used with record {' or '.join(STOCHASTIC_RECORDS)}")
