"""Trajectory and table exports: TUM text for trajectory evaluators (evo), CSV for everything.

Both are written atomically (:mod:`data.atomic`).
"""

from __future__ import annotations

import csv
import os
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from data.atomic import atomic_text
from data.errors import LogError


def write_tum(path: str | os.PathLike, t: ArrayLike, position: ArrayLike,
              quaternion_xyzw: ArrayLike) -> None:
    """TUM trajectory: one line ``timestamp tx ty tz qx qy qz qw`` per pose."""
    t = np.asarray(t, float).ravel()
    p = np.asarray(position, float).reshape(-1, 3)
    q = np.asarray(quaternion_xyzw, float).reshape(-1, 4)
    if not (len(t) == len(p) == len(q)):
        raise LogError(f"TUM export needs equal lengths, got {len(t)}, {len(p)}, {len(q)}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
        raise LogError("TUM export: trajectory contains NaN or Inf")
    with atomic_text(path) as fh:
        fh.write("# timestamp tx ty tz qx qy qz qw\n")
        for row in np.column_stack([t, p, q]):
            fh.write(" ".join(f"{v:.9f}" for v in row) + "\n")


def read_tum(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    data = np.loadtxt(path, comments="#", ndmin=2)
    return data[:, 0], data[:, 1:4], data[:, 4:8]


def write_csv(path: str | os.PathLike, columns: Sequence[str], rows: ArrayLike) -> None:
    """CSV with a header row; ``rows`` (n, len(columns))."""
    rows = np.asarray(rows, float)
    if rows.ndim != 2 or rows.shape[1] != len(columns):
        raise LogError(f"CSV export: {len(columns)} columns but rows of shape {rows.shape}")
    with atomic_text(path) as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        writer.writerows(rows.tolist())
