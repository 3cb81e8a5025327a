"""Traversal alone, sppkit's BVH against Mitsuba 3's (llvm_ad_rgb, Embree), on
the same rays: rays/s for closest hits and for occlusion tests, and how many
rays each finds hitting (they should agree but for rays grazing an edge).

    make bench-rays    # sppkit's half built as `make`'s binary is (dist profile, x86-64-v3), then:
    python3 bench/trace_rays.py [SCENE_FOLDER ...] [--count 4194304] [--threads 2] [--repeats 3] [--profile dist]

(`--count` is rounded down to a square, the camera rays' grid.)

Two sets of rays per scene (an sppkit OBJ folder; default the Cornell box,
the heavy scene of bench/make_heavy_scene.py and, where ../shared has it,
Sponza exported to OBJ and cut to Kd and Ke as bench/paths_per_second.py's
like-for-like row has it, since sppkit would test the cut-outs of an OBJ
with textures and Mitsuba would not): coherent camera rays, Mitsuba's
own camera rays of the scene's first camera key in scanline order; and
incoherent rays, from uniform points in the middle 90% of the scene's box in
uniform directions. sppkit's half is `cargo bench -p render --bench rays`;
Mitsuba's is `ray_intersect_preliminary` (no surface interaction) and
`ray_test`, warm, timed around `dr.eval`. Where paths/s
(bench/paths_per_second.py) compares whole renderers, this shows how much of
the gap is the traversal.
"""

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from mitsuba_scene import import_mitsuba, scene_dict  # noqa: E402
from paths_per_second import SHARED_SPONZA, export_obj, material_copy  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def camera_rays(mi, scene, count):
    """Mitsuba's camera rays through a square grid of pixel centres."""
    side = int(np.sqrt(count))
    y, x = np.mgrid[0:side, 0:side]
    sensor = scene.sensors()[0]
    positions = mi.Point2f(((x.ravel() + 0.5) / side).astype(np.float32), ((y.ravel() + 0.5) / side).astype(np.float32))
    ray, _ = sensor.sample_ray(0.0, 0.5, positions, mi.Point2f(0.5, 0.5))
    return np.stack([np.array(ray.o.x), np.array(ray.o.y), np.array(ray.o.z),
                     np.array(ray.d.x), np.array(ray.d.y), np.array(ray.d.z)], axis=1).astype(np.float32)


def scattered_rays(scene, count):
    bbox = scene.bbox()
    low, high = np.array(bbox.min), np.array(bbox.max)
    centre, half = (low + high) / 2, (high - low) / 2 * 0.9
    rng = np.random.default_rng(1)
    origins = centre + half * rng.uniform(-1.0, 1.0, (count, 3))
    directions = rng.normal(size=(count, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return np.concatenate([origins, directions], axis=1).astype(np.float32)


def mitsuba_rates(mi, dr, scene, rays, repeats):
    """Median rays/s of closest hits and occlusion tests, and their counts."""
    ray = mi.Ray3f(mi.Point3f(*(rays[:, i].copy() for i in range(3))),
                   mi.Vector3f(*(rays[:, i].copy() for i in range(3, 6))))
    dr.eval(ray)

    def timed(query):
        result = query()
        dr.eval(result)
        dr.sync_thread()
        seconds = []
        for _ in range(repeats):
            start = time.perf_counter()
            again = query()
            dr.eval(again)
            dr.sync_thread()
            seconds.append(time.perf_counter() - start)
        return len(rays) / statistics.median(seconds), result

    closest, hit = timed(lambda: scene.ray_intersect_preliminary(ray, coherent=False).is_valid())
    occluded, blocked = timed(lambda: scene.ray_test(ray))
    return closest, int(np.count_nonzero(np.array(hit))), occluded, int(np.count_nonzero(np.array(blocked)))


def rays_bench(args):
    """The cargo command of sppkit's rays bench in `args.profile`."""
    return ["cargo", "bench", "--quiet", "--locked", "--profile", args.profile, "-p", "render", "--bench", "rays"]


def sppkit_rates(scene_path, rays_path, args):
    command = rays_bench(args) + ["--", scene_path, rays_path, "--threads", str(args.threads),
                                  "--repeats", str(args.repeats)]
    out = subprocess.run(command, check=True, capture_output=True, text=True, cwd=REPO).stdout
    match = re.search(r"closest hit ([\d.]+) M rays/s \((\d+) hit\), occlusion ([\d.]+) M rays/s \((\d+) blocked\)", out)
    if not match:
        raise SystemExit(f"unexpected output of the rays bench: {out}")
    return float(match[1]) * 1e6, int(match[2]), float(match[3]) * 1e6, int(match[4])


def default_scenes(work):
    """The Cornell box, the heavy scene and, where ../shared has it, Sponza as an untextured OBJ, made in `work`."""
    heavy = os.path.join(work, "heavy")
    subprocess.run([sys.executable, os.path.join(REPO, "bench", "make_heavy_scene.py"), heavy], check=True,
                   capture_output=True)
    scenes = [os.path.join(REPO, "scenes", "cornell-box"), heavy]
    if os.path.exists(SHARED_SPONZA):
        exported = export_obj(SHARED_SPONZA, os.path.join(work, "sponza-obj"))
        scenes.append(material_copy(exported, os.path.join(work, "sponza"), ["Kd", "Ke"]))
    else:
        print(f"Sponza not traced: {SHARED_SPONZA} is absent (../shared is not here)\n")
    return scenes


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scenes", nargs="*")
    parser.add_argument("--count", type=int, default=1 << 22)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--profile", default="bench",
                        help="the Cargo profile of sppkit's rays bench; `make bench-rays` passes `make`'s (dist), "
                             "with its RUSTFLAGS")
    args = parser.parse_args()
    args.count = int(np.sqrt(args.count)) ** 2

    mi = import_mitsuba("llvm_ad_rgb")
    import drjit as dr

    dr.set_thread_count(args.threads)
    subprocess.run(rays_bench(args) + ["--no-run"], check=True, cwd=REPO)
    with tempfile.TemporaryDirectory() as work:
        scenes = args.scenes or default_scenes(work)
        print(f"{args.count} rays a set, {args.threads} threads, median of {args.repeats}; M rays/s, sppkit / "
              "Mitsuba (rays hit or blocked, sppkit / Mitsuba)\n")
        print("| scene | rays | closest hit | ratio | occlusion | ratio |")
        print("|---|---|---|---|---|---|")
        for scene_path in scenes:
            scene = mi.load_dict(scene_dict(scene_path, work, 64, 64, 1, materials="diffuse"))
            for kind, rays in [("camera", camera_rays(mi, scene, args.count)),
                               ("scattered", scattered_rays(scene, args.count))]:
                rays_path = os.path.join(work, "rays.bin")
                rays.astype("<f4").tofile(rays_path)
                ours = sppkit_rates(os.path.abspath(scene_path), rays_path, args)
                theirs = mitsuba_rates(mi, dr, scene, rays, args.repeats)
                print(f"| {os.path.basename(scene_path.rstrip('/'))} | {kind} "
                      f"| {ours[0] / 1e6:.1f} / {theirs[0] / 1e6:.1f} ({ours[1]} / {theirs[1]}) "
                      f"| {ours[0] / theirs[0]:.2f}x "
                      f"| {ours[2] / 1e6:.1f} / {theirs[2] / 1e6:.1f} ({ours[3]} / {theirs[3]}) "
                      f"| {ours[2] / theirs[2]:.2f}x |")


if __name__ == "__main__":
    main()
