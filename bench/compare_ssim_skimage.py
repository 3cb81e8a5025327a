"""sppkit's metrics against scikit-image and numpy on real rendered frames.

Renders three frames of a scene at 4 spp and at 64 spp (different seeds), then
for each frame compares `sppkit metrics --json` with scikit-image's
structural_similarity(data_range=1, channel_axis=-1, gaussian_weights=True,
sigma=1.5, use_sample_covariance=False) and with PSNR and RMSE computed by numpy,
all after Reinhard tonemapping. Fails if any differs by more than --tolerance.

    python3 bench/compare_ssim_skimage.py [--sppkit target/release/sppkit] [--scene scenes/cornell-box]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile

try:
    import numpy as np
except ImportError:  # reported in main(), where --skip-without-* decides
    np = None

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from skips import skip  # noqa: E402


def run(*args):
    return subprocess.run(args, check=True, capture_output=True, text=True).stdout


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sppkit", default=os.path.join(REPO, "target", "release", "sppkit"))
    parser.add_argument("--scene", default=os.path.join(REPO, "scenes", "cornell-box"))
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--tolerance", type=float, default=1e-4)
    parser.add_argument("--skip-without-skimage", action="store_true")
    args = parser.parse_args()
    try:
        if np is None:
            raise ImportError("numpy is not installed")
        from skimage.metrics import structural_similarity
    except ImportError as err:
        if args.skip_without_skimage:
            skip(f"the scikit-image comparison: {err} (pip install -r bench/requirements.txt)")
            return
        raise

    worst = 0.0
    with tempfile.TemporaryDirectory() as work:
        sets = {}
        for spp, seed in [(4, 1), (64, 2)]:
            frames = os.path.join(work, f"frames-{spp}")
            run(args.sppkit, "render", "--scene", args.scene, "--width", str(args.size), "--height", str(args.size),
                "--spp", str(spp), "--seed", str(seed), "--frames", "0..3", "--out", frames, "--quiet")
            data = os.path.join(work, f"data-{spp}")
            run(args.sppkit, "dataset", "build", "--frames", frames, "--out", data, "--quiet")
            sets[spp] = (frames, np.load(os.path.join(data, "color.npy")).astype(np.float64))
        tonemap = lambda v: np.clip((np.maximum(v, 0) / (np.maximum(v, 0) + 1)) ** (1 / 2.2), 0, 1)
        for frame in range(3):
            ours = json.loads(run(args.sppkit, "metrics", os.path.join(sets[4][0], f"frame_{frame:05}.exr"),
                                  os.path.join(sets[64][0], f"frame_{frame:05}.exr"), "--json"))
            # sppkit tonemaps in float32; so does this, to compare like with like.
            image = tonemap(sets[4][1][frame].astype(np.float32)).astype(np.float64)
            reference = tonemap(sets[64][1][frame].astype(np.float32)).astype(np.float64)
            mse = np.mean((image - reference) ** 2)
            theirs = {
                "ssim": structural_similarity(image, reference, data_range=1, channel_axis=-1, gaussian_weights=True,
                                              sigma=1.5, use_sample_covariance=False),
                "psnr": 10 * np.log10(1 / mse),
                "rmse": np.sqrt(mse),
            }
            for key, value in theirs.items():
                difference = abs(ours[key] - value)
                worst = max(worst, difference if key != "psnr" else difference / 100)
                print(f"frame {frame} {key}: sppkit {ours[key]:.8f}, reference {value:.8f}, |difference| {difference:.2e}")
    if worst > args.tolerance:
        sys.exit(f"sppkit's metrics differ from scikit-image/numpy by {worst:.2e} > {args.tolerance}")
    print(f"agreement within {args.tolerance} (worst {worst:.2e})")


if __name__ == "__main__":
    main()
