"""Shared test settings: tolerances per quantity, kept in one place."""

from __future__ import annotations

import os

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")

#: Tolerances per quantity (SI units).
TOL_POSITION_M = 1e-9
TOL_ANGLE_RAD = 1e-8
TOL_PIXEL_PX = 1e-6
TOL_JACOBIAN_FD = 1e-6  # central differences with h = 1e-6


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
