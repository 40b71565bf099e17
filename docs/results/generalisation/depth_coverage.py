#!/usr/bin/env python3
"""Invalid depth around the peg tip, and the angle error split by it (docs: "The nearer camera").

    python3 depth_coverage.py SET [ESTIMATES.csv ...]

SET is a dataset folder (`runs/datasets/...`, from `generalisation.json`); each ESTIMATES.csv
is `train eval --run RUN --data SET --estimates FILE`. Prints the share of invalid depth
pixels (raw 0) in the 24 px square at the frame centre (where the mount aims at the tip; the
centre of the 96 px window of a 320x240 frame) and in the whole window, and for each
estimates file the circular angle MAE over the scenes whose square is more than half invalid
and over the others. An analysis aid for the docs, not part of pih (needs numpy and Pillow).
"""
import csv
import sys

import numpy as np
from PIL import Image


def main() -> None:
    root, estimates = sys.argv[1], sys.argv[2:]
    rows = list(csv.DictReader(open(f"{root}/samples.csv")))
    centre, window = [], []
    for row in rows:
        d = np.array(Image.open(f"{root}/{row['depth']}"))
        h, w = d.shape
        cy, cx = h // 2, w // 2
        centre.append((d[cy - 12 : cy + 12, cx - 12 : cx + 12] == 0).mean())
        window.append((d[cy - 48 : cy + 48, cx - 48 : cx + 48] == 0).mean())
    centre, window = np.array(centre), np.array(window)
    gone = centre > 0.5
    print(
        f"{root}: {len(rows)} scenes; invalid depth: centre 24 px {100 * centre.mean():.1f} % "
        f"({gone.sum()} scenes more than half), 96 px window {100 * window.mean():.1f} %"
    )
    for path in estimates:
        err = np.full(len(rows), np.nan)
        for e in csv.DictReader(open(path)):
            a = float(e["alpha_deg"]) - float(e["alpha_true_deg"])
            err[int(e["index"])] = abs((a + 180.0) % 360.0 - 180.0)
        if np.isnan(err).any():
            sys.exit(f"{path}: {int(np.isnan(err).sum())} scenes of {root} have no estimate; "
                     "run `train eval` without --split")
        print(
            f"{path}: angle MAE {err.mean():.2f} deg; centre more than half invalid "
            f"{err[gone].mean():.2f} deg ({gone.sum()}), the others {err[~gone].mean():.2f} deg"
        )


if __name__ == "__main__":
    main()
