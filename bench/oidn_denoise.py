#!/usr/bin/env python3
"""Denoises a data set's frames with Intel Open Image Denoise (OIDN 2.x, its
prebuilt "RT" weights, high quality) for the OIDN row of Table 2.

OIDN sees what a user would give it: the noisy radiance (not de-modulated),
with the data set's albedo and normal buffers, marked clean (`clean_aux`) when
the data set takes them from a guide render. It writes OUT/outputs.npy
(float32 [frames, height, width, 3], radiance, which `sppkit eval --outputs`
scores exactly as it scores the models) and OUT/timing.json (seconds per frame,
OIDN's version, the settings).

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
    for name, array in [("color", color), ("albedo", albedo), ("normal", normal)]:
        if not np.isfinite(array).all():
            fail(f"{args.input / (name + '.npy')}: holds NaN or infinite values")
    clean_aux = manifest.get("guides") is not None

    outputs = np.empty(color.shape, dtype=np.float32)
    # The first call creates OIDN's device and filter; time the frames after it.
    pyoidn.denoise(np.ascontiguousarray(color[0]), np.ascontiguousarray(albedo[0]),
                   np.ascontiguousarray(normal[0]), hdr=True, clean_aux=clean_aux, quality=args.quality)
    start = time.perf_counter()
    for index in range(color.shape[0]):
        outputs[index] = pyoidn.denoise(
            np.ascontiguousarray(color[index]),
            np.ascontiguousarray(albedo[index]),
            np.ascontiguousarray(normal[index]),
            hdr=True,
            clean_aux=clean_aux,
            quality=args.quality,
        )
    seconds = time.perf_counter() - start
    if not np.isfinite(outputs).all():
        fail("OIDN produced NaN or infinite values")

    args.out.mkdir(parents=True, exist_ok=True)
    write_atomically(args.out / "outputs.npy", lambda file: np.save(file, outputs))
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
    write_atomically(args.out / "timing.json", lambda file: file.write(text.encode()))
    print(f"OIDN: {color.shape[0]} frames, {timing['seconds_per_frame'] * 1000:.1f} ms per frame", file=sys.stderr)


if __name__ == "__main__":
    main()
