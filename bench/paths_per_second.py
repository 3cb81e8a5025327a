"""Rendering speed of sppkit against Mitsuba 3 (llvm_ad_rgb) on the same scenes
and settings, in the same run: paths per second with 2 threads, one-bounce
paths (sppkit --max-bounces 1, Mitsuba path max_depth 3), 256x256, 64 spp.
Mitsuba's scalar_rgb variant renders the same scenes beside it: the same
integrator and Embree, one path at a time as sppkit traces them, so that
the table separates what the vectorised design is worth from the rest.

    make bench    # the binary `make` builds (Cargo.toml's dist profile), then:
    python3 bench/paths_per_second.py --sppkit target/dist/sppkit [--threads 2] [--repeats 3]

Scenes: the shipped Cornell box, the Cornell box with 295,000 sphere triangles
from bench/make_heavy_scene.py, and the Sponza glTF of ../shared (or
`--sponza PATH`; its CameraMain, under a uniform sky): sppkit renders the glTF
with its textures and alpha-masked plants; Mitsuba renders the same triangles
exported to OBJ by `cargo run --release -p scene --example export_obj` (base
colours only, no cut-outs, and every material Lambertian), which favours
Mitsuba; three more rows render that OBJ with both renderers, like for like
(not part of #17's floor, which names the glTF): cut to Kd and Ke (the same
Lambertian surfaces); cut to Kd, Ke and `map_Kd` (the same textured
Lambertian surfaces, Mitsuba's `bitmap` bilinear as sppkit's lookups; no
cut-outs), which says what the textures cost each renderer; and cut to Kd,
Ke, `map_Kd`, Pr, Pm, Ni and `norm` (glossy, textured and normal-mapped, no
cut-outs: sppkit's metallic-roughness reading of the MTL against Mitsuba's
`principled` BSDF inside `normalmap`, bench/mitsuba_scene.py), which says
what the glTF's kind of materials costs each.
sppkit renders each scene twice, interleaved: with its materials (`--materials full`, the
default: glTF metallic-roughness and normal maps) and Lambertian in the base
colour (`--materials diffuse`), so that the cost of the materials shows beside
the comparison. Rays/s counts camera, shadow and bounce rays; Mitsuba counts
none, so its rays/s is its paths/s times sppkit's rays a path, a lower bound
(its path integrator traces the same camera and bounce rays and a shadow ray
for every light sample, where sppkit skips those aimed below the surface).
The sppkit figure excludes scene
loading and BVH building (reported apart with peak memory); the Mitsuba figure
is a warm render (kernels already compiled), excluding scene loading.

Each repeat renders with sppkit (full, then diffuse) and then with Mitsuba,
so that the two renderers alternate and a change in the machine's speed
touches both. It ends by saying whether #17's floor holds: sppkit's paths/s
(with its materials) at least Mitsuba's on every scene, medians of the
repeats, and on the Cornell box sppkit's whole process (load, BVH, render,
EXR write: the wall time of `sppkit render`) no slower than Mitsuba's warm
render alone.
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
SHARED_SPONZA = os.path.normpath(os.path.join(REPO, "..", "shared", "scenes-ext", "sponza-amd-capsaicin",
                                              "Sponza.gltf"))


def sppkit_run(binary, scene, args, out, extra=()):
    command = [binary, "render", "--scene", scene, *extra, "--width", str(args.size), "--height", str(args.size),
               "--spp", str(args.spp), "--seed", "1", "--frames", "0..1", "--out", out, "--threads",
               str(args.threads), "--force", "--quiet"]
    start = time.perf_counter()
    stderr = subprocess.run(command, check=True, capture_output=True, text=True).stderr
    wall = time.perf_counter() - start
    match = re.search(r"\(([\d.]+) M paths/s, ([\d.]+) M rays/s; BVH built in ([\d.]+) s; peak memory (\d+) MiB\)",
                      stderr)
    if not match:
        raise SystemExit(f"unexpected sppkit output: {stderr}")
    return {"rate": float(match[1]) * 1e6, "rays": float(match[2]) * 1e6, "bvh": float(match[3]),
            "memory": int(match[4]), "wall": wall}


def cpu_model():
    """The processor as Linux names it, with its logical CPUs: the ratio to
    Mitsuba's vectorised variant moves with it (0.40-0.45x on the Cornell box
    on one machine, 0.78x on an AMD EPYC of the same size, bench/README.md)."""
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
    except OSError:
        names = []
    return f"{names[0] if names else 'an unnamed processor'}, {os.cpu_count()} logical CPUs"


def export_obj(gltf, folder):
    """`gltf` written as an sppkit OBJ folder with its CameraMain, by the
    scene crate's exporter."""
    subprocess.run(["cargo", "run", "--release", "--quiet", "-p", "scene", "--example", "export_obj", "--",
                    gltf, folder, "CameraMain"], check=True, cwd=REPO, capture_output=True)
    return folder


def material_copy(folder, copy, keep):
    """`folder`'s OBJ scene with its MTL cut to the statements in `keep`
    (with `newmtl`), its other files linked: the scene Mitsuba renders of it,
    for sppkit to render like for like."""
    statements = {"newmtl", *keep}
    os.makedirs(copy)
    for name in os.listdir(folder):
        source, target = os.path.join(folder, name), os.path.join(copy, name)
        if name.endswith(".mtl"):
            with open(source) as f:
                lines = [line for line in f if (line.split() or [""])[0] in statements]
            with open(target, "w") as f:
                f.writelines(lines)
        else:
            os.symlink(source, target)
    return copy


def spread(row):
    """The lowest and highest of a row's paired ratios."""
    return f"{row['paired_ratios'][0]:.2f}-{row['paired_ratios'][-1]:.2f}x"


class Mitsuba:
    """A scene loaded in one of Mitsuba's variants and rendered once, so that
    the kernels are compiled: what `render` times is a warm render."""

    def __init__(self, mi, dr, variant, scene_path, work, args, materials):
        self.mi, self.dr, self.variant, self.paths = mi, dr, variant, args.size * args.size * args.spp
        mi.set_variant(variant)
        start = time.perf_counter()
        self.scene = mi.load_dict(scene_dict(scene_path, work, args.size, args.size, args.spp, materials=materials))
        self.load = time.perf_counter() - start
        self.seed = 0
        self.render()

    def render(self):
        """Seconds for one render."""
        self.seed += 1
        self.mi.set_variant(self.variant)
        start = time.perf_counter()
        image = self.mi.render(self.scene, seed=self.seed)
        self.dr.eval(image)
        self.dr.sync_thread()
        return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--spp", type=int, default=64)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sppkit", default=os.path.join(REPO, "target", "release", "sppkit"))
    parser.add_argument("--sponza", default=SHARED_SPONZA if os.path.exists(SHARED_SPONZA) else None,
                        help="Sponza.gltf (default ../shared/scenes-ext/sponza-amd-capsaicin/Sponza.gltf where "
                             "it exists)")
    args = parser.parse_args()
    if not args.sponza:
        print(f"Sponza not measured: {SHARED_SPONZA} is absent (../shared is not here); pass --sponza PATH")

    mi = import_mitsuba("llvm_ad_rgb")
    import drjit as dr

    dr.set_thread_count(args.threads)
    rows = []
    with tempfile.TemporaryDirectory() as work:
        heavy = os.path.join(work, "heavy")
        subprocess.run([sys.executable, os.path.join(REPO, "bench", "make_heavy_scene.py"), heavy], check=True,
                       capture_output=True)
        # (name, sppkit's scene, Mitsuba's where it differs, sppkit's flags, whether #17's floor counts it,
        # how Mitsuba reads the MTL materials: bench/mitsuba_scene.py)
        scenes = [("cornell-box (36 triangles)", os.path.join(REPO, "scenes", "cornell-box"), None, (), True,
                   "diffuse"),
                  ("heavy (295,036 triangles)", heavy, None, (), True, "diffuse")]
        if args.sponza:
            exported = export_obj(args.sponza, os.path.join(work, "sponza-obj"))
            sky = os.path.join(exported, "scene.toml")
            with open(sky, "w") as f:
                f.write("[sky]\nradiance = [1.0, 1.0, 1.0]\n")
            scenes.append(("sponza (262,087 triangles)", args.sponza, exported,
                           ("--environment", sky, "--camera-name", "CameraMain"), True, "diffuse"))
            for keep, materials, label in [(["Kd", "Ke"], "diffuse", "untextured"),
                                           (["Kd", "Ke", "map_Kd"], "diffuse-textured", "with its base-colour textures"),
                                           (["Kd", "Ke", "map_Kd", "Pr", "Pm", "Ni", "norm"], "principled",
                                            "glossy, with its textures and normal maps")]:
                copy = material_copy(exported, os.path.join(work, f"sponza-{materials}"), keep)
                scenes.append((f"sponza, the OBJ {label}, both renderers", copy, None,
                               ("--environment", os.path.join(copy, "scene.toml")), False, materials))
        for name, path, mitsuba_path, extra, floor, materials in scenes:
            mitsuba = Mitsuba(mi, dr, "llvm_ad_rgb", mitsuba_path or path, work, args, materials)
            mitsuba_scalar = Mitsuba(mi, dr, "scalar_rgb", mitsuba_path or path, work, args, materials)
            runs, diffuse_runs, mitsuba_seconds, scalar_seconds = [], [], [], []
            for _ in range(args.repeats):
                runs.append(sppkit_run(args.sppkit, path, args, os.path.join(work, "out"), extra))
                diffuse_runs.append(sppkit_run(args.sppkit, path, args, os.path.join(work, "out"),
                                               (*extra, "--materials", "diffuse")))
                mitsuba_seconds.append(mitsuba.render())
                scalar_seconds.append(mitsuba_scalar.render())
            rows.append({
                "name": name,
                "floor": floor,
                "ours": statistics.median(r["rate"] for r in runs),
                "ours_rays": statistics.median(r["rays"] for r in runs),
                "rays_per_path": statistics.median(r["rays"] / r["rate"] for r in runs),
                "ours_diffuse": statistics.median(r["rate"] for r in diffuse_runs),
                "theirs": mitsuba.paths / statistics.median(mitsuba_seconds),
                "theirs_scalar": mitsuba.paths / statistics.median(scalar_seconds),
                "ours_wall": statistics.median(r["wall"] for r in runs),
                "theirs_seconds": statistics.median(mitsuba_seconds),
                # Each repeat's sppkit render over the Mitsuba render beside it: the spread says how far the
                # machine's drift moves a ratio within one run.
                "paired_ratios": sorted(run["rate"] * seconds / mitsuba.paths
                                        for run, seconds in zip(runs, mitsuba_seconds)),
                "bvh": runs[0]["bvh"],
                "memory": runs[0]["memory"],
                "load": mitsuba.load,
            })

    print(f"{args.size}x{args.size}, {args.spp} spp, one bounce, {args.threads} threads, median of {args.repeats}, "
          f"sppkit ({args.sppkit}) and Mitsuba alternating, on {cpu_model()}\n")
    print("| scene | sppkit M paths/s | sppkit diffuse M paths/s | Mitsuba llvm M paths/s | ratio | repeats' ratios "
          "| Mitsuba scalar M paths/s | ratio to scalar "
          "| sppkit M rays/s (rays a path) | Mitsuba M rays/s, at least | sppkit whole process | Mitsuba warm render "
          "| sppkit BVH build | sppkit peak memory | Mitsuba scene load |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        print(f"| {row['name']} | {row['ours'] / 1e6:.2f} | {row['ours_diffuse'] / 1e6:.2f} | {row['theirs'] / 1e6:.2f} "
              f"| {row['ours'] / row['theirs']:.2f}x | {spread(row)} | {row['theirs_scalar'] / 1e6:.2f} "
              f"| {row['ours'] / row['theirs_scalar']:.2f}x | {row['ours_rays'] / 1e6:.2f} ({row['rays_per_path']:.2f}) "
              f"| {row['theirs'] * row['rays_per_path'] / 1e6:.2f} "
              f"| {row['ours_wall']:.2f} s | {row['theirs_seconds']:.2f} s "
              f"| {row['bvh']:.3f} s | {row['memory']} MiB | {row['load']:.2f} s |")
    print("\nThe repeats' ratios are each repeat's sppkit render over the Mitsuba render next to it, lowest and "
          "highest: how far the machine's drift moves a ratio within this run.")
    print("\nsppkit counts its rays (camera, shadow and bounce rays). Mitsuba does not; its figure is its paths/s "
          "times sppkit's rays a path, a lower bound: its path integrator traces the same camera and bounce rays, "
          "and a shadow ray for every light sample, where sppkit skips those below the surface.\n")
    verdicts = [(f"paths/s on {row['name']}: {row['ours'] / row['theirs']:.2f}x (repeats {spread(row)})",
                 row["ours"] >= row["theirs"])
                for row in rows if row["floor"]]
    cornell = rows[0]
    verdicts.append((f"Cornell box, sppkit's whole process {cornell['ours_wall']:.2f} s against Mitsuba's warm render "
                     f"{cornell['theirs_seconds']:.2f} s", cornell["ours_wall"] <= cornell["theirs_seconds"]))
    if not args.sponza:
        verdicts.append(("Sponza not measured (--sponza PATH)", False))
    for text, holds in verdicts:
        print(f"- {'holds' if holds else 'does not hold'}: {text}")
    unsteady = [row["name"] for row in rows if row["floor"] and row["ours"] >= row["theirs"]
                and row["paired_ratios"][0] < 1.0]
    if unsteady:
        print(f"- of these, a repeat's pair fell below 1.0x on {', '.join(unsteady)}: the median holds, not every "
              "repeat")
    print(f"\nThe floor of #17 (at least 1.0x Mitsuba llvm warm): {'holds' if all(h for _, h in verdicts) else 'does not hold'}")


if __name__ == "__main__":
    main()
