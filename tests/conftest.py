"""Shared fixtures: a seeded generator and small configs."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from safin.config import SimConfig

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("SAFIN_SHARED", REPO.parent / "shared"))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def tiny_cfg() -> SimConfig:
    return SimConfig(horizon=2.0)
