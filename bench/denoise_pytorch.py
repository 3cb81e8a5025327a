#!/usr/bin/env python3
"""Denoises an sppkit data set in PyTorch with a model `sppkit export` wrote,
the way `sppkit denoise` does (`sppkit.torch.denoise_dataset`), into one
.npy file of radiance, float32 [frames, height, width, 3] (what `sppkit eval
--outputs` scores). An existing file is replaced only with --force.

    pip install ./python -r bench/requirements-torch.txt
    sppkit export --model MODEL --out model.safetensors
    python3 bench/denoise_pytorch.py --model model.safetensors --input DATASET --out outputs.npy

Exits 75 where the sppkit package, torch or safetensors is missing.
"""
import argparse
import os
import sys

import numpy as np


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", required=True, help="the .safetensors file of `sppkit export`")
    parser.add_argument("--input", required=True, help="a data set folder (manifest.json, color/albedo/normal.npy)")
    parser.add_argument("--out", required=True, help="the .npy file to write")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (default: torch's)")
    parser.add_argument("--force", action="store_true", help="replace --out if it exists")
    args = parser.parse_args()
    if os.path.exists(args.out) and not args.force:
        print(f"error: {args.out} exists; refusing to replace it (--force replaces it)", file=sys.stderr)
        sys.exit(1)
    try:
        import torch
        import sppkit.torch
    except ImportError as err:
        print(f"skipped: {err} (pip install ./python -r bench/requirements-torch.txt)", file=sys.stderr)
        sys.exit(75)
    if args.threads:
        torch.set_num_threads(args.threads)
    model = sppkit.torch.load_model(args.model)
    frames, height, width, _ = np.load(os.path.join(args.input, "color.npy"), mmap_mode="r").shape
    # Written frame by frame into the file, not held in memory: 1000 frames of
    # 1024x1024 are 12 GB.
    tmp = args.out + ".partial.npy"
    outputs = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float32, shape=(frames, height, width, 3))
    for t, frame in enumerate(sppkit.torch.denoise_dataset(model, args.input)):
        outputs[t] = frame
    outputs.flush()
    del outputs
    os.replace(tmp, args.out)
    print(f"{frames} frames denoised into {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
