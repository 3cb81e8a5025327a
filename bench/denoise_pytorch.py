#!/usr/bin/env python3
"""Denoises an sppkit data set in PyTorch with a model `sppkit export` wrote,
the way `sppkit denoise` does: colour de-modulated by the albedo and raised
to the input exponent, normals as they are, frames in order with the
recurrent state carried, edges padded by repeating the last row and column,
the output re-modulated by the albedo, negative radiance raised to zero.

    pip install -r bench/requirements-torch.txt
    sppkit export --model MODEL --out model.safetensors
    python3 bench/denoise_pytorch.py --model model.safetensors --input DATASET --out outputs.npy

Writes radiance (an existing file only with --force) as float32 [frames, height, width, 3] (what
`sppkit eval --outputs` scores). Exits 75 where torch or safetensors is
missing.
"""
import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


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
        import sppkit_network
    except ImportError as err:
        print(f"skipped: {err} (pip install -r bench/requirements-torch.txt)", file=sys.stderr)
        sys.exit(75)
    if args.threads:
        torch.set_num_threads(args.threads)
    net, metadata = sppkit_network.from_safetensors(args.model)
    exponent = float(metadata["input_color_exponent"])
    predicts_nonlinear = metadata["predicts_nonlinear"] == "true"
    multiple = int(metadata["size_multiple"])
    channels = int(metadata["input_channels"])
    with open(os.path.join(args.input, "manifest.json")) as f:
        epsilon = float(json.load(f)["demodulation_epsilon"])
    color, albedo, normal = (np.load(os.path.join(args.input, f"{name}.npy"), mmap_mode="r") for name in ("color", "albedo", "normal"))
    frames, height, width, _ = color.shape
    padded = (-(-height // multiple) * multiple, -(-width // multiple) * multiple)
    # Written frame by frame into the file, not held in memory: 1000 frames of
    # 1024x1024 are 12 GB.
    tmp = args.out + ".partial.npy"
    outputs = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float32, shape=(frames, height, width, 3))
    hidden = None
    with torch.no_grad():
        for t in range(frames):
            a = np.asarray(albedo[t], dtype=np.float32)
            demodulated = np.asarray(color[t], dtype=np.float32) / (a + np.float32(epsilon))
            planes = [np.maximum(demodulated, 0) ** np.float32(exponent), np.asarray(normal[t], dtype=np.float32)]
            if channels == 9:
                planes.append(a)
            x = np.concatenate(planes, axis=2)
            x = np.pad(x, ((0, padded[0] - height), (0, padded[1] - width), (0, 0)), mode="edge")
            out, hidden = net(torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))[None], hidden)
            out = out[0].numpy().transpose(1, 2, 0)[:height, :width]
            if predicts_nonlinear:
                out = np.maximum(out, 0) ** np.float32(1 / exponent)
            # Radiance is not negative: sppkit raises a linear layer's negative outputs to zero.
            outputs[t] = np.maximum(out * (a + np.float32(epsilon)), np.float32(0))
    outputs.flush()
    del outputs
    os.replace(tmp, args.out)
    print(f"{frames} frames denoised into {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
