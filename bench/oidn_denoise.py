#!/usr/bin/env python3
"""Denoises a data set's frames with Intel Open Image Denoise (OIDN 2.x, its
prebuilt "RT" weights, high quality) for the OIDN row of Table 2.

OIDN sees what a user would give it: the noisy radiance (not de-modulated),
with the data set's albedo and normal buffers, marked clean (`clean_aux`) when
the data set takes them from a guide render. It writes OUT/outputs.npy
(float32 [frames, height, width, 3], radiance, which `sppkit eval --outputs`
scores exactly as it scores the models) and OUT/timing.json (seconds per frame,
OIDN's version, the settings). An outputs.npy it did not write is never
replaced.

Exits 75 (EX_TEMPFAIL) with a message when the `pyoidn` package is missing, so
that a pipeline can record the row as skipped; any other failure exits 1.
"""

import argparse
import json
import os
import sys
import time
from pathlib import Path

MISSING = 75


def fail(message):
    print(f"oidn_denoise: {message}", file=sys.stderr)
    sys.exit(1)


def load(dataset, name, expected_shape):
    import numpy as np

    path = dataset / name
    try:
        array = np.load(path, mmap_mode="r")
    except (OSError, ValueError) as err:
        fail(f"{path}: {err}")
    if array.dtype != np.float32 or array.ndim != 4 or array.shape[3] != 3:
        fail(f"{path}: expected float32 [frames, height, width, 3], got {array.dtype} {array.shape}")
    if expected_shape is not None and array.shape != expected_shape:
        fail(f"{path}: shape {array.shape} differs from color.npy's {expected_shape}")
    return array


def made_by_this_script(timing_path):
    try:
        return json.loads(timing_path.read_text()).get("denoiser", "").startswith("OIDN")
    except (OSError, ValueError, AttributeError):
        return False


def write_atomically(path, write):
    partial = path.with_name(path.name + ".partial")
    with open(partial, "wb") as file:
        write(file)
        file.flush()
        os.fsync(file.fileno())
    os.replace(partial, path)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--input", type=Path, required=True, help="the noisy data set (manifest.json + .npy)")
    parser.add_argument("--out", type=Path, required=True, help="folder for outputs.npy and timing.json")
    parser.add_argument("--quality", default="high", choices=["fast", "balanced", "high"])
    args = parser.parse_args()

    try:
        import numpy as np
        import pyoidn
        from pyoidn.version import oidn_version
    except ImportError as err:
        print(f"oidn_denoise: skipped: {err.name} is not installed (pip install pyoidn numpy)", file=sys.stderr)
        sys.exit(MISSING)

    manifest_path = args.input / "manifest.json"
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, ValueError) as err:
        fail(f"{manifest_path}: {err}")
    color = load(args.input, "color.npy", None)
    albedo = load(args.input, "albedo.npy", color.shape)
    normal = load(args.input, "normal.npy", color.shape)
    clean_aux = manifest.get("guides") is not None

    args.out.mkdir(parents=True, exist_ok=True)
    outputs_path, timing_path = args.out / "outputs.npy", args.out / "timing.json"
    if outputs_path.exists() and not made_by_this_script(timing_path):
        fail(f"{outputs_path}: exists and was not written by oidn_denoise.py (no timing.json of ours); refusing to replace it")

    def frame(index):
        buffers = [np.ascontiguousarray(array[index]) for array in (color, albedo, normal)]
        for name, buffer in zip(("color", "albedo", "normal"), buffers):
            if not np.isfinite(buffer).all():
                fail(f"{args.input / (name + '.npy')}: frame {index} holds NaN or infinite values")
        return buffers

    # Written frame by frame into a memory map under a temporary name, so that
    # a long sequence never has to fit in memory and a killed run leaves no
    # outputs.npy behind.
    partial = outputs_path.with_name(outputs_path.name + ".partial")
    outputs = np.lib.format.open_memmap(partial, mode="w+", dtype=np.float32, shape=color.shape)
    try:
        # The first call creates OIDN's device and filter; time the frames after it.
        pyoidn.denoise(*frame(0), hdr=True, clean_aux=clean_aux, quality=args.quality)
        start = time.perf_counter()
        for index in range(color.shape[0]):
            denoised = pyoidn.denoise(*frame(index), hdr=True, clean_aux=clean_aux, quality=args.quality)
            if not np.isfinite(denoised).all():
                fail(f"OIDN produced NaN or infinite values in frame {index}")
            outputs[index] = denoised
        seconds = time.perf_counter() - start
        outputs.flush()
        del outputs
        with open(partial, "rb+") as file:
            os.fsync(file.fileno())
    except BaseException:
        partial.unlink(missing_ok=True)
        raise

    timing = {
        "denoiser": f"OIDN {oidn_version} (pyoidn)",
        "quality": args.quality,
        "clean_aux": clean_aux,
        "frames": int(color.shape[0]),
        "width": int(color.shape[2]),
        "height": int(color.shape[1]),
        "seconds_per_frame": seconds / color.shape[0],
        "threads": os.cpu_count(),
    }
    text = json.dumps(timing, indent=2) + "\n"
    # timing.json first: it is what marks outputs.npy as this script's.
    write_atomically(timing_path, lambda file: file.write(text.encode()))
    os.replace(partial, outputs_path)
    print(f"OIDN: {color.shape[0]} frames, {timing['seconds_per_frame'] * 1000:.1f} ms per frame", file=sys.stderr)


if __name__ == "__main__":
    main()
