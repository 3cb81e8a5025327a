"""Rendering speed of sppkit against Mitsuba 3 (llvm_ad_rgb) on the same scenes
and settings, in the same run: paths per second with 2 threads, one-bounce
paths (sppkit --max-bounces 1, Mitsuba path max_depth 3), 256x256, 64 spp.

    cargo build --release && python3 bench/paths_per_second.py [--threads 2] [--repeats 3]

Scenes: the shipped Cornell box, the Cornell box with 295,000 sphere triangles
from bench/make_heavy_scene.py, and with `--sponza PATH` the Sponza glTF (its
CameraMain, under a uniform sky): sppkit renders the glTF with its textures and
alpha-masked plants; Mitsuba renders the same triangles exported to OBJ by
`cargo run --release -p scene --example export_obj` (base colours only, no
cut-outs, and every material Lambertian), which favours Mitsuba. sppkit renders
each scene twice, interleaved: with its materials (`--materials full`, the
default: glTF metallic-roughness and normal maps) and Lambertian in the base
colour (`--materials diffuse`), so that the cost of the materials shows beside
the comparison. The sppkit figure excludes scene
loading and BVH building (reported apart with peak memory); the Mitsuba figure
is a warm render (kernels already compiled), excluding scene loading.
"""

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(__file__))
from mitsuba_scene import import_mitsuba, scene_dict  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def sppkit_run(binary, scene, args, out, extra=()):
    command = [binary, "render", "--scene", scene, *extra, "--width", str(args.size), "--height", str(args.size),
               "--spp", str(args.spp), "--seed", "1", "--frames", "0..1", "--out", out, "--threads",
               str(args.threads), "--force", "--quiet"]
    stderr = subprocess.run(command, check=True, capture_output=True, text=True).stderr
    match = re.search(r"\(([\d.]+) M paths/s; BVH built in ([\d.]+) s; peak memory (\d+) MiB\)", stderr)
    if not match:
        raise SystemExit(f"unexpected sppkit output: {stderr}")
    return float(match[1]) * 1e6, float(match[2]), int(match[3])


def mitsuba_run(mi, dr, scene_path, work, args):
    start = time.perf_counter()
    scene = mi.load_dict(scene_dict(scene_path, work, args.size, args.size, args.spp, diffuse=True))
    load = time.perf_counter() - start
    image = mi.render(scene, seed=0)
    dr.eval(image)
    rates = []
    for seed in range(1, args.repeats + 1):
        start = time.perf_counter()
        image = mi.render(scene, seed=seed)
        dr.eval(image)
        dr.sync_thread()
        rates.append(args.size * args.size * args.spp / (time.perf_counter() - start))
    return statistics.median(rates), load


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--spp", type=int, default=64)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sppkit", default=os.path.join(REPO, "target", "release", "sppkit"))
    parser.add_argument("--sponza", help="Sponza.gltf (e.g. ../shared/scenes-ext/sponza-amd-capsaicin/Sponza.gltf)")
    args = parser.parse_args()

    mi = import_mitsuba("llvm_ad_rgb")
    import drjit as dr

    dr.set_thread_count(args.threads)
    rows = []
    with tempfile.TemporaryDirectory() as work:
        heavy = os.path.join(work, "heavy")
        subprocess.run([sys.executable, os.path.join(REPO, "bench", "make_heavy_scene.py"), heavy], check=True,
                       capture_output=True)
        scenes = [("cornell-box (36 triangles)", os.path.join(REPO, "scenes", "cornell-box"), None, ()),
                  ("heavy (295,036 triangles)", heavy, None, ())]
        if args.sponza:
            exported = os.path.join(work, "sponza-obj")
            subprocess.run(["cargo", "run", "--release", "--quiet", "-p", "scene", "--example", "export_obj", "--",
                            args.sponza, exported, "CameraMain"], check=True, cwd=REPO)
            sky = os.path.join(exported, "scene.toml")
            with open(sky, "w") as f:
                f.write("[sky]\nradiance = [1.0, 1.0, 1.0]\n")
            scenes.append(("sponza (262,087 triangles)", args.sponza, exported,
                           ("--environment", sky, "--camera-name", "CameraMain")))
        for name, path, mitsuba_path, extra in scenes:
            runs, diffuse_runs = [], []
            for _ in range(args.repeats):
                runs.append(sppkit_run(args.sppkit, path, args, os.path.join(work, "out"), extra))
                diffuse_runs.append(sppkit_run(args.sppkit, path, args, os.path.join(work, "out"),
                                               (*extra, "--materials", "diffuse")))
            ours = statistics.median(r[0] for r in runs)
            ours_diffuse = statistics.median(r[0] for r in diffuse_runs)
            theirs, mitsuba_load = mitsuba_run(mi, dr, mitsuba_path or path, work, args)
            rows.append((name, ours, ours_diffuse, theirs, runs[0][1], runs[0][2], mitsuba_load))

    print(f"{args.size}x{args.size}, {args.spp} spp, one bounce, {args.threads} threads, median of {args.repeats}\n")
    print("| scene | sppkit M paths/s | sppkit diffuse M paths/s | Mitsuba llvm M paths/s | ratio | sppkit BVH build "
          "| sppkit peak memory | Mitsuba scene load |")
    print("|---|---|---|---|---|---|---|---|")
    for name, ours, ours_diffuse, theirs, bvh, memory, load in rows:
        print(f"| {name} | {ours / 1e6:.2f} | {ours_diffuse / 1e6:.2f} | {theirs / 1e6:.2f} | {ours / theirs:.2f}x "
              f"| {bvh:.3f} s | {memory} MiB | {load:.2f} s |")


if __name__ == "__main__":
    main()
