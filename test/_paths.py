"""Paths of the repository, for every test (the one definition of ``REPO``)."""
from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
