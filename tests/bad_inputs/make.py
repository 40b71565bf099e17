#!/usr/bin/env python3
"""Writes the bad-input corpus next to this file (run once; the files are committed).

Each file is one malformed input a user or a hostile file could hand pih. `tests/bad_inputs.rs`
feeds every one to the code that reads it and asserts a typed error that names the file and,
where the format has one, the position — with no panic and bounded memory.
"""
import os, struct, zlib

HERE = os.path.dirname(os.path.abspath(__file__))


def out(rel, data):
    path = os.path.join(HERE, rel)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode())


def chunk(kind, data):
    body = kind + data
    return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)


def png(w, h, color, depth, rows, palette=None):
    """A PNG of w x h; rows are the raw scanlines (filter byte included)."""
    ihdr = struct.pack(">IIBBBBB", w, h, depth, color, 0, 0, 0)
    data = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
    if palette:
        data += chunk(b"PLTE", palette)
    return data + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b"")


W, H = 8, 6
rgb = png(W, H, 2, 8, b"".join(b"\x00" + bytes(range(3 * W)) for _ in range(H)))
depth16 = png(W, H, 0, 16, b"".join(b"\x00" + b"\x10\x00" * W for _ in range(H)))

# PNG: each read as the kind the name ends in (`.rgb.png` colour, `.depth.png` depth).
out("png/truncated.rgb.png", rgb[: len(rgb) // 2])
out("png/garbage.rgb.png", b"not a png at all")
out("png/header_bomb.rgb.png", png(60000, 60000, 2, 8, b"\x00"))
out("png/header_bomb.depth.png", png(60000, 60000, 0, 16, b"\x00"))
out("png/palette.depth.png", png(W, H, 3, 8, b"".join(b"\x00" + bytes(W) for _ in range(H)), palette=b"\x00\x00\x00\xff\xff\xff"))
out("png/eight_bit.depth.png", png(W, H, 0, 8, b"".join(b"\x00" + bytes(W) for _ in range(H))))
out("png/rgb_as.depth.png", rgb)

# Datasets: a valid dataset.toml and PNGs, one broken thing each.
META = """format = 1
task = "classic_pih"
camera = "stereo"
peg_diameter_mm = 8.0
hole_diameter_mm = 10.0
r_max_mm = 9.0
in_threshold_mm = 1.0
depth_scale_m = 0.0001
[intrinsics]
fx = 100.0
fy = 100.0
cx = 4.0
cy = 3.0
"""
HEADER = "id,rgb,depth,alpha_deg,r_mm,split\n"
GOOD = "a,rgb/a.png,depth/a.png,10,1,train\n"
datasets = {
    "shifted_row": GOOD + "b,rgb/a.png,10,1,train\n",
    "bad_utf8": GOOD.encode() + b"b,rgb/\xff\xfe.png,depth/a.png,10,1,train\n",
    "duplicate_id": GOOD + "a,rgb/a.png,depth/a.png,20,1,val\n",
    "dotdot_path": GOOD + "b,../../etc/passwd,depth/a.png,10,1,train\n",
    "nan_label": GOOD + "b,rgb/a.png,depth/a.png,NaN,1,train\n",
    "wrong_size": GOOD,
}
for name, rows in datasets.items():
    base = f"datasets/{name}"
    out(f"{base}/dataset.toml", META)
    out(f"{base}/samples.csv", HEADER.encode() + (rows if isinstance(rows, bytes) else rows.encode()))
    out(f"{base}/rgb/a.png", rgb)
    other = png(W + 1, H, 0, 16, b"".join(b"\x00" + b"\x10\x00" * (W + 1) for _ in range(H)))
    out(f"{base}/depth/a.png", other if name == "wrong_size" else depth16)

# Training configs (TOML).
TINY = """name = "bad"
[data.synth]
task = "classic_pih"
n = 20
[model]
variant = "rgb"
width = 0.125
input_size = 32
[train]
epochs = 1
"""
out("toml/unknown_key.toml", TINY.replace("epochs = 1", "epochs = 1\nepoch = 3"))
out("toml/nan_lr.toml", TINY.replace("epochs = 1", "epochs = 1\nlr = nan"))
out("toml/wrong_type.toml", TINY.replace("epochs = 1", 'epochs = "one"'))
out("toml/not_toml.toml", "name = [unclosed\n")
