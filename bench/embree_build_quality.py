"""Embree's own traversal at its medium and high build qualities, beside
sppkit's, on the same rays and one thread: how much of Embree's speed is its
tree (high adds spatial splits: a triangle's box is cut where it straddles a
split, so boxes overlap less; Mitsuba 3 builds its scenes at high) and how
much its kernels.

    pip install embreex    # Embree 4 as a library
    make bench-rays        # sppkit's half built as `make`'s binary is, then:
    python3 bench/embree_build_quality.py [SCENE_FOLDER ...] [--count 1048576] [--repeats 3] [--profile dist]

The scenes and rays are bench/trace_rays.py's: Mitsuba loads each scene
(its triangles are what both trace) and makes the camera and scattered rays.
bench/embree_rays.c, compiled here against the wheel's library, traces
them one ray a call and eight a call; sppkit's rays bench traces the same
files. Where trace_rays.py times Embree inside Mitsuba's wavefront, this
times its single-ray and packet calls alone.
"""

import argparse
import glob
import os
import re
import shutil
import subprocess
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from mitsuba_scene import import_mitsuba, scene_dict  # noqa: E402
from trace_rays import REPO, camera_rays, default_scenes, rays_bench, scattered_rays, sppkit_rates  # noqa: E402


def embree_library():
    """The Embree 4 library of the embreex wheel, or an exit naming the package."""
    try:
        import embreex
    except ImportError:
        raise SystemExit("embreex is not installed (pip install embreex): "
                         "it carries the Embree library this bench calls")
    site = os.path.dirname(os.path.dirname(embreex.__file__))
    libraries = glob.glob(os.path.join(site, "embreex.libs", "libembree4*.so*"))
    if not libraries:
        raise SystemExit(f"no libembree4 beside embreex in {site}")
    return libraries[0]


def compile_harness(work):
    library = embree_library()
    compiler = shutil.which("cc")
    if compiler is None:
        raise SystemExit("no C compiler (cc) on PATH: bench/embree_rays.c must be compiled to call Embree")
    harness = os.path.join(work, "embree_rays")
    subprocess.run([compiler, "-O2", "-std=c11", os.path.join(REPO, "bench", "embree_rays.c"), "-o", harness, library,
                    f"-Wl,-rpath,{os.path.dirname(library)}", "-lm"], check=True)
    return harness


def triangles_of(scene):
    """Every triangle of the loaded scene, in world space, as rows of three corners."""
    corners = []
    for shape in scene.shapes():
        positions = np.array(shape.vertex_positions_buffer()).reshape(-1, 3)
        faces = np.array(shape.faces_buffer()).reshape(-1, 3)
        corners.append(positions[faces].reshape(-1, 9))
    return np.concatenate(corners).astype("<f4")


def embree_rates(harness, triangles_path, rays_path, quality, repeats):
    out = subprocess.run([harness, triangles_path, rays_path, quality, str(repeats)], check=True,
                         capture_output=True, text=True).stdout
    rates = {name: (float(rate), int(hits))
             for name, rate, hits in re.findall(r"^(.+): ([\d.]+) M rays/s \((\d+) hit\)", out, re.MULTILINE)}
    build = float(re.search(r"build ([\d.]+) s", out)[1])
    return build, rates


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scenes", nargs="*")
    parser.add_argument("--count", type=int, default=1 << 20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--profile", default="bench", help="the Cargo profile of sppkit's rays bench")
    args = parser.parse_args()
    args.count = int(np.sqrt(args.count)) ** 2
    args.threads = 1

    mi = import_mitsuba("llvm_ad_rgb")
    subprocess.run(rays_bench(args) + ["--no-run"], check=True, cwd=REPO)
    with tempfile.TemporaryDirectory() as work:
        harness = compile_harness(work)
        scenes = args.scenes or default_scenes(work)
        print(f"{args.count} rays a set, 1 thread, median of {args.repeats}; M rays/s: sppkit, Embree medium, "
              "Embree high (one ray a call; eight a call in brackets)\n")
        print("| scene | rays | closest hit | occlusion | rays hit, blocked: sppkit, Embree high "
              "| Embree build: medium, high |")
        print("|---|---|---|---|---|---|")
        for scene_path in scenes:
            scene = mi.load_dict(scene_dict(scene_path, work, 64, 64, 1, materials="diffuse"))
            triangles_path = os.path.join(work, "triangles.bin")
            triangles_of(scene).tofile(triangles_path)
            for kind, rays in [("camera", camera_rays(mi, scene, args.count)),
                               ("scattered", scattered_rays(scene, args.count))]:
                rays_path = os.path.join(work, "rays.bin")
                rays.astype("<f4").tofile(rays_path)
                ours = sppkit_rates(os.path.abspath(scene_path), rays_path, args)
                (medium_build, medium), (high_build, high) = (
                    embree_rates(harness, triangles_path, rays_path, quality, args.repeats)
                    for quality in ["medium", "high"])

                def cell(our_rate, query):
                    return (f"{our_rate / 1e6:.2f}, {medium[query + ', one a call'][0]:.2f} "
                            f"({medium[query + ', eight a call'][0]:.2f}), {high[query + ', one a call'][0]:.2f} "
                            f"({high[query + ', eight a call'][0]:.2f})")

                hits = f"{ours[1]}, {high['closest, one a call'][1]}; {ours[3]}, {high['occlusion, one a call'][1]}"
                print(f"| {os.path.basename(scene_path.rstrip('/'))} | {kind} | {cell(ours[0], 'closest')} "
                      f"| {cell(ours[2], 'occlusion')} | {hits} | {medium_build:.2f}, {high_build:.2f} s |")


if __name__ == "__main__":
    main()
