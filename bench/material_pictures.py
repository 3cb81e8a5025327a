"""Renders the before/after pictures of the README's "Materials": each glTF
asset with `--materials diffuse` (every surface Lambertian in its base colour,
the renderer before it read materials) and with its materials (`--materials
full`), 128 spp, Reinhard-tonemapped, into docs/materials/.

    cargo build --release && python3 bench/material_pictures.py [--sppkit PATH] [--spp N]

The assets are in ../shared/scenes-ext/ (skipped with a message where absent).
The breakfast room has no light of its own (see its SOURCE.md), and Sponza's
CameraMain is lit by sky alone: both get the sky (and the room a sun) written
here.
"""

import argparse
import os
import sys
import tempfile

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, "scenes"))
from make_previews import render_png  # noqa: E402

EXTERNAL = os.path.join(REPO, "..", "shared", "scenes-ext")
SKY = "[sky]\nradiance = [1.0, 1.0, 1.0]\n"
SKY_AND_SUN = SKY + "[sun]\ndirection = [0.4, 0.6, 0.7]\nirradiance = [6.0, 5.6, 5.0]\nangular_diameter_deg = 0.53\n"
ASSETS = [
    ("sponza", "sponza-amd-capsaicin/Sponza.gltf", ["--camera-name", "CameraMain"], SKY),
    ("breakfast-room", "breakfast-room-amd-capsaicin/BreakfastRoom.gltf", ["--camera-name", "CameraMain"], SKY_AND_SUN),
    ("stained-glass-lamp", "stained-glass-lamp/glTF-JPG-PNG/StainedGlassLamp.gltf", [], SKY),
]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sppkit", default=os.path.join(REPO, "target", "release", "sppkit"))
    parser.add_argument("--spp", type=int, default=128)
    args = parser.parse_args()
    out = os.path.join(REPO, "docs", "materials")
    os.makedirs(out, exist_ok=True)
    with tempfile.TemporaryDirectory() as work:
        for name, relative, flags, environment in ASSETS:
            scene = os.path.join(EXTERNAL, relative)
            if not os.path.exists(scene):
                print(f"skipping {name}: {scene} is absent")
                continue
            sky = os.path.join(work, f"{name}.toml")
            with open(sky, "w") as f:
                f.write(environment)
            for materials in ("diffuse", "full"):
                render_png(args.sppkit, scene, os.path.join(out, f"{name}-{materials}.png"), spp=args.spp,
                           extra=(*flags, "--environment", sky, "--materials", materials))


if __name__ == "__main__":
    main()
