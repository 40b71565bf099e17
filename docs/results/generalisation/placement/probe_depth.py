#!/usr/bin/env python3
"""The distance a window in millimetres measures: the median valid depth of the probe window
(docs: "The camera's placement, a window in millimetres and a second renderer in training").

    python3 probe_depth.py SET [SIZE_FRAC]

SET is a dataset folder (`runs/datasets/...`); SIZE_FRAC the probe window's side as a share of
the frame's shorter side (0.4, the quick start's). Prints, over the scenes, the 5th, 50th and
95th percentiles of the median valid depth inside the centred probe window (what
`data::Patch::window` measures, in mm) and the least share of its pixels with depth. An
analysis aid for the docs, not part of pih (needs numpy and Pillow).
"""
import glob
import os
import sys
import tomllib

import numpy as np
from PIL import Image


def main() -> None:
    root = sys.argv[1]
    frac = float(sys.argv[2]) if len(sys.argv) > 2 else 0.4
    with open(os.path.join(root, "dataset.toml"), "rb") as f:
        meta = tomllib.load(f)
    w, h, scale = meta["width"], meta["height"], meta["depth_scale_m"]
    side = frac * min(w, h)
    x0, y0 = int(max(0.5 * w - 0.5 * side, 0)), int(max(0.5 * h - 0.5 * side, 0))
    x1, y1 = int(min(0.5 * w + 0.5 * side, w)), int(min(0.5 * h + 0.5 * side, h))
    medians, shares = [], []
    for path in sorted(glob.glob(os.path.join(root, "depth", "*.png"))):
        d = np.asarray(Image.open(path)).astype(np.int64)[y0:y1, x0:x1]
        valid = d[d > 0]
        shares.append(valid.size / d.size)
        if valid.size:
            medians.append(np.median(valid) * scale * 1e3)
    p5, p50, p95 = np.percentile(medians, [5, 50, 95])
    print(
        f"{root}: {len(shares)} scenes, probe {x1 - x0}x{y1 - y0} px: median depth "
        f"{p5:.1f} / {p50:.1f} / {p95:.1f} mm (5th / 50th / 95th percentile); "
        f"least share with depth {min(shares):.2f}"
    )


if __name__ == "__main__":
    main()
