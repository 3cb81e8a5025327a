"""Renders an sppkit scene with sppkit and with Mitsuba 3 and compares them.

Both render frame 0 of the scene's camera path with one-bounce light paths
(sppkit `--max-bounces 1`, Mitsuba `path` with max_depth 3), a box pixel filter
and float32 output. Prints, per channel, the relative error of the image mean
and the mean relative error over 16x16-pixel blocks (block means average away
most Monte Carlo noise), with the noise level those figures have at this spp,
estimated from two sppkit renders with different seeds.

`--metal-blocks ROUGHNESS` renders a copy of the Cornell box whose two blocks
are a white GGX conductor of that glTF roughness (alpha = roughness squared),
Mitsuba's `roughconductor` on its side (see bench/mitsuba_scene.py); sppkit
renders it with Mitsuba's separable Smith masking (`--masking separable`).

    python3 bench/crosscheck_mitsuba.py scenes/cornell-box --size 256 --spp 1024
    python3 bench/crosscheck_mitsuba.py scenes/cornell-box --metal-blocks 0.3
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile

try:
    import numpy as np
except ImportError:  # reported in main(), where --skip-without-* decides
    np = None

sys.path.insert(0, os.path.dirname(__file__))
from mitsuba_scene import import_mitsuba, scene_dict  # noqa: E402
from skips import skip  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def render_sppkit(binary, scene, size, spp, seed, out, height=None, extra=()):
    """Frame 0 of `scene`, size x height (square by default), one bounce."""
    subprocess.run(
        [binary, "render", "--scene", scene, *extra, "--width", str(size), "--height", str(height or size), "--spp",
         str(spp), "--seed", str(seed), "--frames", "0..1", "--out", out, "--max-bounces", "1", "--force", "--quiet"],
        check=True,
    )
    return os.path.join(out, "frame_00000.exr")


def with_metal_blocks(scene, roughness, work):
    """A copy of the Cornell box folder whose blocks are a white conductor."""
    copy = os.path.join(work, "metal-blocks")
    shutil.copytree(scene, copy)
    obj = os.path.join(copy, "cornell-box.obj")
    with open(obj) as f:
        lines = f.read().split("\n")
    block = None
    for i, line in enumerate(lines):
        if line.startswith("o "):
            block = line[2:].strip() in ("short_block", "tall_block")
        elif line.startswith("usemtl") and block:
            lines[i] = "usemtl metal"
    if "usemtl metal" not in lines:
        raise SystemExit(f"{scene}: no short_block or tall_block object to make metal")
    with open(obj, "w") as f:
        f.write("\n".join(lines))
    with open(os.path.join(copy, "cornell-box.mtl"), "a") as f:
        f.write(f"\nnewmtl metal\nKd 1 1 1\nPm 1\nPr {roughness}\n")
    return copy


def read_rgb(mi, path):
    channels = dict(mi.Bitmap(path).split())
    return np.array(channels["<root>"], dtype=np.float64)


def block_means(image, block=16):
    h, w, c = image.shape
    return image[: h // block * block, : w // block * block].reshape(h // block, block, w // block, block, c).mean(axis=(1, 3))


def compare(test, reference):
    mean_rel = np.abs(test.mean(axis=(0, 1)) - reference.mean(axis=(0, 1))) / reference.mean(axis=(0, 1))
    bt, br = block_means(test), block_means(reference)
    valid = br > 1e-3
    block_rel = [float(np.mean(np.abs(bt[..., c] - br[..., c])[valid[..., c]] / br[..., c][valid[..., c]])) for c in range(3)]
    return [float(x) for x in mean_rel], block_rel


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scene")
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--spp", type=int, default=1024)
    parser.add_argument("--variant", default="llvm_ad_rgb")
    parser.add_argument("--sppkit", default=os.path.join(REPO, "target", "release", "sppkit"))
    parser.add_argument("--metal-blocks", type=float, metavar="ROUGHNESS",
                        help="make the Cornell box's blocks a white GGX conductor of this roughness")
    parser.add_argument("--json", help="also write the figures to this file")
    parser.add_argument("--max-error", type=float,
                        help="fail unless every channel's relative error of the mean is below this")
    parser.add_argument("--skip-without-mitsuba", action="store_true",
                        help="exit successfully, with a message, where Mitsuba is not installed")
    args = parser.parse_args()

    try:
        if np is None:
            raise ImportError("numpy is not installed")
        mi = import_mitsuba(args.variant)
    except ImportError as err:
        if args.skip_without_mitsuba:
            skip(f"the Mitsuba cross-check: {err} (pip install -r bench/requirements.txt)")
            return
        raise
    with tempfile.TemporaryDirectory() as work:
        if args.metal_blocks is not None:
            args.scene = with_metal_blocks(args.scene, args.metal_blocks, work)
        extra = ["--masking", "separable"] if args.metal_blocks is not None else []
        ours = read_rgb(mi, render_sppkit(args.sppkit, args.scene, args.size, args.spp, 1, os.path.join(work, "a"),
                                          extra=extra))
        ours_again = read_rgb(mi, render_sppkit(args.sppkit, args.scene, args.size, args.spp, 2, os.path.join(work, "b"),
                                                extra=extra))
        scene = mi.load_dict(scene_dict(args.scene, work, args.size, args.size, args.spp))
        theirs = np.array(mi.render(scene, seed=7), dtype=np.float64)

    mean_rel, block_rel = compare(ours, theirs)
    noise_mean_rel, noise_block_rel = compare(ours, ours_again)
    result = {
        "scene": args.scene if args.metal_blocks is None else "cornell-box with metal blocks",
        "metal_blocks_roughness": args.metal_blocks,
        "size": args.size,
        "spp": args.spp,
        "mitsuba_variant": args.variant,
        "mean_sppkit": ours.mean(axis=(0, 1)).tolist(),
        "mean_mitsuba": theirs.mean(axis=(0, 1)).tolist(),
        "relative_error_of_mean": mean_rel,
        "mean_relative_error_16x16_blocks": block_rel,
        "same_figures_between_two_sppkit_seeds": {
            "relative_error_of_mean": noise_mean_rel,
            "mean_relative_error_16x16_blocks": noise_block_rel,
        },
    }
    print(json.dumps(result, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    if args.max_error is not None and max(mean_rel) >= args.max_error:
        raise SystemExit(f"sppkit and Mitsuba disagree: relative error of the mean {mean_rel} >= {args.max_error}")


if __name__ == "__main__":
    main()
