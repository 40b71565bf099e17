#!/usr/bin/env python3
"""One line per generalisation table: the figures the docs' run tables quote.

    python3 summary.py [--source RUN [--target DEG]] GEN [GEN ...]

GEN is a run folder (its `generalisation.json`, written by `train generalise`) or a
`generalisation.json` itself (e.g. of `--out DIR`). Prints, per table, the angle MAE in
domain, at 75 mm, at 101 mm, with the bend ≤ 40°, on the renderer (with its radius MAE), and
the mean angle MAE of the rows of pih's generator that shift a factor (every row but *in
domain* and *renderer*: 17 for the quick start's shifts). With `--source RUN` (the run a
fine-tuned model started from), also the share of the source's gap to its own in-domain
figure that the renderer and the 75 mm rows recovered: (source - tuned) / (source - source in
domain); `--target DEG` measures the renderer's share against that figure instead (e.g. the
angle MAE of a model trained on the renderer's own scenes, `train eval --run runs/oracle_alt
--data SET`). An analysis aid for the docs, not part of pih.
"""
import json
import sys
from pathlib import Path


def rows(path: str) -> dict:
    p = Path(path)
    if p.is_dir():
        p = p / "generalisation.json"
    table = json.loads(p.read_text())
    out = {"run": table["run"], "shifted": []}
    for row in table["rows"]:
        m = row["metrics"]
        angle, radius = m["angle_mae_deg"], m["radius_mae_mm"]
        factor, evaluated = row["factor"], row["evaluated"]
        if factor == "in domain":
            out["in domain"] = angle
            continue
        if factor == "renderer":
            out["renderer"] = (angle, radius)
            continue
        out["shifted"].append(angle)
        if factor == "camera distance" and evaluated.startswith("75 mm"):
            out["75 mm"] = angle
        if factor == "camera distance" and evaluated.startswith("101 mm"):
            out["101 mm"] = angle
        if factor == "peg bend" and "40" in evaluated:
            out["bend"] = angle
    return out


def main(argv: list) -> None:
    source, target = None, None
    if len(argv) >= 2 and argv[0] == "--source":
        source, argv = rows(argv[1]), argv[2:]
        target = source["in domain"]
        if len(argv) >= 2 and argv[0] == "--target":
            target, argv = float(argv[1]), argv[2:]
    if not argv:
        sys.exit(__doc__)
    print("| run | in domain | 75 mm | 101 mm | bend ≤ 40° | renderer | mean of shifted (n) |"
          + (" renderer gap recovered | 75 mm gap recovered |" if source else ""))
    for path in argv:
        r = rows(path)
        ren = r["renderer"]
        line = (f"| `{Path(r['run']).name}` | {r['in domain']:.2f}° | {r['75 mm']:.2f}° | "
                f"{r['101 mm']:.2f}° | {r['bend']:.2f}° | {ren[0]:.2f}° / {ren[1]:.3f} mm | "
                f"{sum(r['shifted']) / len(r['shifted']):.2f}° ({len(r['shifted'])}) |")
        if source:
            def share(before: float, after: float, goal: float) -> str:
                return f"{(before - after) / (before - goal):.1%}"
            line += (f" {share(source['renderer'][0], ren[0], target)} |"
                     f" {share(source['75 mm'], r['75 mm'], source['in domain'])} |")
        print(line)


if __name__ == "__main__":
    main(sys.argv[1:])
