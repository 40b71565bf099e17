#!/usr/bin/env python3
"""Radius error by band of the true radius, and what a label-consistent decoder would change.

    python3 radius_bands.py RUN [RUN ...]

RUN is a run folder with its `estimates.csv` (the test split, written by `train`). Prints per
band of the true radius the MAE and the mean signed error, then the radius MAE when each
estimate is mapped through the inverse of the soft label's decoded mean (`train.labels`:
Gaussian of 0.75 bins over 16 bins of [0, 6] mm, centre clamped to the last bin, Eq 5.1 with
threshold 0.05) — applied to the decoded value, an approximation of re-decoding the
probabilities. An analysis aid for the docs, not part of pih (needs numpy).
"""
import csv
import sys

import numpy as np

BINS, R_MAX, SIGMA, THRESHOLD = 16, 6.0, 0.75, 0.05
CENTRES = (np.arange(BINS) + 0.5) * R_MAX / BINS


def label(r: float) -> np.ndarray:
    position = min(max(r / R_MAX * BINS - 0.5, 0.0), BINS - 1.0)
    w = np.exp(-0.5 * ((np.arange(BINS) - position) / SIGMA) ** 2)
    return w / w.sum()


def eq51(p: np.ndarray) -> float:
    kept = np.where(p >= THRESHOLD, p, 0.0)
    return float((CENTRES * kept).sum() / kept.sum())


GRID = np.linspace(0.0, R_MAX, 6001)
MEAN = np.array([eq51(label(r)) for r in GRID])  # non-decreasing in r


def inverse(v: float) -> float:
    """The first r whose label decodes to v (linear between grid points)."""
    i = int(np.searchsorted(MEAN, v))
    if i <= 0:
        return float(GRID[0])
    if i >= len(MEAN):
        return float(GRID[-1])
    a, b = MEAN[i - 1], MEAN[i]
    return float(GRID[i - 1] + (v - a) / max(b - a, 1e-12) * (GRID[i] - GRID[i - 1]))


def main() -> None:
    bands = [(1.5, 2.5), (2.5, 3.5), (3.5, 4.5), (4.5, 5.5), (5.5, 6.01)]
    for run in sys.argv[1:]:
        rows = list(csv.DictReader(open(f"{run}/estimates.csv")))
        t = np.array([float(x["r_true_mm"]) for x in rows])
        e = np.array([float(x["r_mm"]) for x in rows])
        print(f"{run}: {len(rows)} samples, radius MAE {np.abs(e - t).mean():.3f} mm")
        for lo, hi in bands:
            s = (t >= lo) & (t < hi)
            print(f"  r in [{lo}, {min(hi, 6.0)}): n={s.sum():3d}  MAE {np.abs(e - t)[s].mean():.3f}"
                  f"  mean error {(e - t)[s].mean():+.3f} mm")
        e2 = np.array([inverse(v) for v in e])
        print(f"  through the label's inverse: radius MAE {np.abs(e2 - t).mean():.3f} mm")


if __name__ == "__main__":
    main()
