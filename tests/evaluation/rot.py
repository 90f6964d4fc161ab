"""Rotation matrices about one axis, in degrees, for the hand-computed metric cases."""

from __future__ import annotations

import numpy as np


def rz(deg: float) -> np.ndarray:
    """(3, 3) rotation by `deg` degrees about z."""
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def rx(deg: float) -> np.ndarray:
    """(3, 3) rotation by `deg` degrees about x."""
    a = np.deg2rad(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
