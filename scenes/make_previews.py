"""Renders the pictures in scenes/README.md: frame 0 of each shipped scene at
256x256, 256 spp, Reinhard-tonemapped to sRGB PNG (numpy and the standard
library only).

    cargo build --release && python3 scenes/make_previews.py
"""

import os
import struct
import subprocess
import sys
import tempfile
import zlib

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SPPKIT = os.path.join(REPO, "target", "release", "sppkit")
SCENES = ["cornell-box", "classroom", "atrium", "courtyard"]


def write_png(path, rgb8):
    height, width, _ = rgb8.shape
    raw = b"".join(b"\x00" + rgb8[y].tobytes() for y in range(height))
    chunk = lambda kind, data: struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


def render_png(sppkit, scene, png, width=256, height=256, spp=256, extra=()):
    """Frame 0 of `scene` (with `extra` render flags), Reinhard-tonemapped to an sRGB-gamma PNG."""
    with tempfile.TemporaryDirectory() as work:
        frames, data = os.path.join(work, "frames"), os.path.join(work, "data")
        subprocess.run([sppkit, "render", "--scene", scene, *extra, "--width", str(width), "--height", str(height),
                        "--spp", str(spp), "--seed", "1", "--frames", "0..1", "--out", frames, "--quiet"], check=True)
        subprocess.run([sppkit, "dataset", "build", "--frames", frames, "--out", data, "--quiet"], check=True)
        color = np.load(os.path.join(data, "color.npy"))[0]
    tonemapped = np.clip(color / (color + 1.0), 0.0, 1.0) ** (1.0 / 2.2)
    write_png(png, (tonemapped * 255.0 + 0.5).astype(np.uint8))
    print(png)


def main():
    sppkit = sys.argv[1] if len(sys.argv) > 1 else SPPKIT
    for name in SCENES:
        render_png(sppkit, os.path.join(REPO, "scenes", name), os.path.join(REPO, "scenes", "previews", name + ".png"))


if __name__ == "__main__":
    main()
