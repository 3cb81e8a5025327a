"""Runs sppkit's benchmarks and writes docs/measurements.md from their results.

    python3 bench/measure.py run [--sppkit BIN] [--only NAME ...]   # `make measurements` runs both
    python3 bench/measure.py page

`run` runs each benchmark of BENCHMARKS (those marked slow only when named
with --only, or with --all) and writes one JSON file per benchmark into
bench/measurements/DATE-COMMIT/: the figures, the command, the commit (and
whether the tree had uncommitted changes), the processor and its vector
extensions, the thread count, the build and the date. A run is a speed figure
only when nothing else of weight runs beside it: `run` says how busy the
machine was when it started and records it.

`page` reads every folder under bench/measurements/ and writes
docs/measurements.md: for each benchmark its latest result, marked stale
where the code it measures has changed since its commit (its `sources`,
compared with git), and the earlier results below it.
"""

import argparse
import datetime
import json
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from check_doc_commands import relocated_pipeline  # noqa: E402 (one way to move a pipeline's files)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(ROOT, "bench", "measurements")
PAGE = os.path.join(ROOT, "docs", "measurements.md")
THREADS = 2


def git(*args):
    return subprocess.run(["git", *args], cwd=ROOT, check=True, capture_output=True, text=True).stdout.strip()


def processor():
    """The processor's model name, its logical CPUs and the vector extensions that matter here."""
    model, flags = None, set()
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name") and model is None:
                    model = line.split(":", 1)[1].strip()
                elif line.startswith("flags") and not flags:
                    flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    model = model or platform.machine()
    vector = sorted(f for f in flags if f in ("avx2", "fma") or f.startswith("avx512"))
    return {"model": model, "logical_cpus": os.cpu_count(), "vector_extensions": vector}


def load_average():
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def timed(command, cwd=ROOT, env=None):
    """Runs `command`; its wall seconds and its output (stdout and stderr)."""
    started = time.monotonic()
    done = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True)
    seconds = time.monotonic() - started
    if done.returncode != 0:
        sys.exit(f"measure: {' '.join(command)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return seconds, done.stdout + done.stderr


def paths_per_second(output):
    match = re.search(r"\(([0-9.]+) M paths/s", output)
    if not match:
        sys.exit(f"measure: no paths/s in the render's output:\n{output[-1000:]}")
    return float(match.group(1))


def render(sppkit, scene, size, spp, frames, extra=()):
    """`sppkit render` of `scene` into a temporary folder: its wall seconds and M paths/s."""
    with tempfile.TemporaryDirectory() as out:
        command = [sppkit, "render", "--scene", scene, "--width", str(size), "--height", str(size), "--spp", str(spp), "--seed", "1",
                   "--frames", frames, "--threads", str(THREADS), "--quiet", *extra, "--out",
                   os.path.join(out, "frames")]
        seconds, output = timed(command)
    # The temporary folder is no part of the command a reader reruns.
    return seconds, paths_per_second(output), [*command[:-1], "OUT"]


def render_speed(scene, size, spp, repeats=3):
    def run(args):
        rates, command = [], None
        for _ in range(repeats):
            _, rate, command = render(args.sppkit, scene, size, spp, "0..1")
            rates.append(rate)
        median = statistics.median(rates)
        return {
            "figure": f"{median:.2f} M paths/s (median of {repeats}; {min(rates):.2f}-{max(rates):.2f})",
            "values": {"paths_per_second_millions": rates},
            "command": " ".join(command[1:]),
        }
    return run


def guides_speed(args):
    """The guides render (`--aovs-only`) against full paths, the same frames."""
    frames, scene, size, spp = "0..40", "scenes/courtyard", 128, 16
    full, _, command = render(args.sppkit, scene, size, spp, frames)
    guides, _, _ = render(args.sppkit, scene, size, spp, frames, ["--aovs-only"])
    return {
        "figure": f"{guides:.1f} s with --aovs-only against {full:.1f} s for full paths ({full / guides:.1f}x)",
        "values": {"aovs_only_seconds": guides, "full_seconds": full},
        "command": " ".join(command[1:]) + " [--aovs-only]",
    }


def step_times(output, who):
    step = re.search(r"training step (\S+): ([0-9.]+) s", output)
    frame = re.search(r"inference (\S+) frame .*: ([0-9.]+) s", output)
    if not step or not frame:
        sys.exit(f"measure: {who} printed no step time:\n{output[-1000:]}")
    return float(step.group(2)), float(frame.group(2))


def training_step(_args):
    """sppkit's training step and inference frame against PyTorch's on the
    CPU, the same network and shapes, in interleaved rounds."""
    sppkit = ["cargo", "bench", "--offline", "-p", "denoise", "--bench", "step", "--", "--steps", "3",
              "--threads", str(THREADS)]
    pytorch = [sys.executable, os.path.join(ROOT, "bench", "denoiser_step_pytorch.py"), "--steps", "3",
               "--threads", str(THREADS)]
    rounds = {"sppkit": [], "pytorch": []}
    for _ in range(2):
        rounds["sppkit"].append(step_times(timed(sppkit)[1], "the step bench"))
        rounds["pytorch"].append(step_times(timed(pytorch)[1], "denoiser_step_pytorch.py"))
    def span(who, index):
        values = [r[index] for r in rounds[who]]
        return f"{min(values):.2f}-{max(values):.2f} s"
    return {
        "figure": f"sppkit {span('sppkit', 0)} a training step (4x7x128x128) against PyTorch {span('pytorch', 0)}; "
                  f"a 1024x1024 inference frame {span('sppkit', 1)} against {span('pytorch', 1)} (2 interleaved rounds)",
        "values": {who: [{"step_seconds": s, "inference_seconds": i} for s, i in r] for who, r in rounds.items()},
        "command": " ".join(sppkit) + " ; python3 bench/denoiser_step_pytorch.py --steps 3 --threads 2",
    }


def demo(args):
    """`make` from a built binary: the demo profile, every step."""
    with tempfile.TemporaryDirectory() as out:
        pipeline = relocated_pipeline("demo", out)
        command = ["make", f"OUT={out}", f"PIPELINE={pipeline}", "PROFILE=demo", f"BUILD={args.build}"]
        seconds, _ = timed(command)
    return {
        "figure": f"{seconds / 60:.1f} min (renders, data sets, eight trainings, evaluations, report)",
        "values": {"seconds": seconds},
        "command": f"make BUILD={args.build} (the binary already built)",
    }


def build(_args):
    """A release build of the workspace from nothing (the dependencies fetched already)."""
    with tempfile.TemporaryDirectory() as target:
        command = ["cargo", "build", "--release", "--offline", "--locked"]
        seconds, _ = timed(command, env={**os.environ, "CARGO_TARGET_DIR": target})
    return {
        "figure": f"{seconds / 60:.1f} min",
        "values": {"seconds": seconds},
        "command": "cargo build --release --locked (an empty target folder)",
    }


# The scenes the lockstep comparison renders: few triangles, and many.
LOCKSTEP_SCENES = ["scenes/cornell-box", "scenes/courtyard"]


def choices(command, values):
    """`command` with the value after each flag of `values` replaced by what it stands for."""
    shown = list(command)
    for flag, value in values.items():
        shown[shown.index(flag) + 1] = value
    return shown


def lockstep_ratios(args, pairs=6):
    """Each 16-lane lockstep the processor has against AVX2's 8 lanes: renders
    in pairs, the order swapped every pair, and each pair's ratio of paths/s."""
    extensions = set(processor()["vector_extensions"])
    wider = ["avx2x16"] + (["avx512x16"] if {"avx512f", "avx512bw", "avx512dq", "avx512vl"} <= extensions else [])
    ratios, parts = {}, []
    for lockstep in wider:
        for scene in LOCKSTEP_SCENES:
            found = []
            for pair in range(pairs):
                order = ["avx2x8", lockstep] if pair % 2 == 0 else [lockstep, "avx2x8"]
                rate = {}
                for name in order:
                    _, rate[name], command = render(args.sppkit, scene, 256, 64, "0..1", ["--lockstep", name])
                found.append(rate[lockstep] / rate["avx2x8"])
            ratios[f"{lockstep} {scene}"] = found
            parts.append(f"{lockstep} on {os.path.basename(scene)} {statistics.median(found):.2f}x "
                         f"({min(found):.2f}-{max(found):.2f})")
    if "avx512x16" not in wider:
        parts.append("avx512x16: this processor has no AVX-512")
    return {
        "figure": f"against avx2x8, median of {pairs} pairs: " + "; ".join(parts),
        "values": {"ratios": ratios},
        "command": " ".join(choices(command[1:], {"--scene": "SCENE", "--lockstep": "|".join(["avx2x8", *wider])})),
    }


SPECIALIZE_PARTS = ["renders", "data-sets", "oidn", "training", "denoising", "scores"]


def specialize_courtyard(args):
    """The README's specialize command on the courtyard, and the time of each part."""
    with tempfile.TemporaryDirectory() as out:
        folder = os.path.join(out, "specialized")
        command = [args.sppkit, "specialize", "--scene", "scenes/courtyard", "--validation-camera",
                   "scenes/courtyard/camera-validation.toml", "--reference-spp", "256", "--quiet", "--out", folder]
        seconds, _ = timed(command)
        with open(os.path.join(folder, "stage-seconds.json")) as file:
            stages = json.load(file)
    parts = {part: 0.0 for part in SPECIALIZE_PARTS}
    for part, stage_seconds in stages.values():
        parts[part] += stage_seconds
    split = ", ".join(f"{part} {value / 60:.1f}" for part, value in parts.items())
    return {
        "figure": f"{seconds / 60:.1f} min ({split} min)",
        "values": {"seconds": seconds, "parts": parts},
        "command": " ".join(command[1:-1]) + " OUT",
    }


# name: (what it measures, how it runs, the paths whose change makes it stale, slow)
BENCHMARKS = {
    "render-cornell": ("Rendering, the Cornell box, 256x256, 64 spp, one bounce",
                       render_speed("scenes/cornell-box", 256, 64), ["crates/render", "crates/scene", "src"], False),
    "render-classroom": ("Rendering, the classroom (glossy, textured), 256x256, 64 spp",
                         render_speed("scenes/classroom", 256, 64), ["crates/render", "crates/scene", "src"], False),
    "render-courtyard": ("Rendering, the courtyard (537k triangles), 256x256, 64 spp",
                         render_speed("scenes/courtyard", 256, 64), ["crates/render", "crates/scene", "src"], False),
    "lockstep": ("Rendering with 16 lanes against AVX2's 8, the same bits: the Cornell box and the courtyard, "
                 "256x256, 64 spp",
                 lockstep_ratios, ["crates/render", "crates/scene", "src"], False),
    "guides": ("The guides render against full paths, courtyard, 40 frames of 128x128 at 16 spp",
               guides_speed, ["crates/render", "crates/scene", "src"], False),
    "training-step": ("A training step of the study's network and batch (4 x 7 x 128x128), and inference at 1024x1024, "
                      "against PyTorch on the CPU",
                      training_step, ["crates/denoise"], False),
    "demo": ("`make`'s demo pipeline, the binary built", demo, ["crates", "src", "pipelines"], False),
    "build": ("Building sppkit from nothing", build, ["Cargo.lock", "Cargo.toml"], True),
    "specialize-courtyard": ("`sppkit specialize` on the courtyard: 1000 frames of 128x128, a 32-frame validation path "
                             "with a 256 spp reference", specialize_courtyard, ["crates", "src"], True),
}


def run(args):
    unknown = [name for name in args.only if name not in BENCHMARKS]
    if unknown:
        sys.exit(f"measure: no benchmark {', '.join(unknown)}; there are {', '.join(BENCHMARKS)}")
    names = args.only or [name for name, (*_, slow) in BENCHMARKS.items() if args.all or not slow]
    commit = git("rev-parse", "--short", "HEAD")
    dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    date = datetime.datetime.now(datetime.timezone.utc)
    folder = os.path.join(RESULTS, f"{date:%Y-%m-%d}-{commit}")
    os.makedirs(folder, exist_ok=True)
    machine = processor()
    load = load_average()
    if load is not None and load > 0.5:
        print(f"measure: the load average is {load:.1f}: something else is running, and speed figures will show it",
              file=sys.stderr)
    for name in names:
        what, measure, sources, _ = BENCHMARKS[name]
        print(f"measure: {name}: {what}", file=sys.stderr)
        result = measure(args)
        record = {
            "name": name, "what": what, **result, "commit": commit, "uncommitted_changes": dirty,
            "date": date.isoformat(timespec="seconds"), "processor": machine, "threads": THREADS,
            "build": args.build, "load_average_at_start": load, "sources": sources,
        }
        path = os.path.join(folder, f"{name}.json")
        with open(path + ".partial", "w") as file:
            json.dump(record, file, indent=1)
            file.write("\n")
        os.replace(path + ".partial", path)
        print(f"measure: {name}: {result['figure']}", file=sys.stderr)


def records():
    found = []
    if not os.path.isdir(RESULTS):
        return found
    for folder in sorted(os.listdir(RESULTS)):
        for name in sorted(os.listdir(os.path.join(RESULTS, folder))):
            if name.endswith(".json"):
                with open(os.path.join(RESULTS, folder, name)) as file:
                    found.append(json.load(file))
    return found


def stale(record):
    """Whether the code the record measured has changed since its commit."""
    try:
        changed = subprocess.run(["git", "diff", "--quiet", record["commit"], "HEAD", "--", *record["sources"]],
                                 cwd=ROOT, capture_output=True)
    except OSError:
        return None
    return None if changed.returncode > 1 else changed.returncode == 1


def describe(record):
    cpu = record["processor"]
    vector = ", ".join(cpu["vector_extensions"]) or "no AVX2"
    return f"{cpu['model']} ({cpu['logical_cpus']} logical CPUs; {vector}), {record['threads']} threads"


def page(_args):
    by_name = {}
    for record in records():
        by_name.setdefault(record["name"], []).append(record)
    lines = [
        "# Measurements",
        "",
        "Generated by `python3 bench/measure.py page` from `bench/measurements/`; `make measurements` runs the",
        "benchmarks and regenerates it. Each figure names its command, the commit it was measured at, the",
        "processor and the date. **Stale** marks a figure whose code has changed since: rerun it before",
        "quoting it. Compare figures only from the same processor, and from one run.",
        "",
        "| benchmark | figure | command | commit | processor | date |",
        "|---|---|---|---|---|---|",
    ]
    history = []
    for name, found in sorted(by_name.items()):
        found.sort(key=lambda r: r["date"])
        latest = found[-1]
        mark = {True: " **stale**", False: "", None: " (freshness unknown)"}[stale(latest)]
        if latest.get("uncommitted_changes"):
            mark += " (uncommitted changes)"
        lines.append(f"| {latest['what']} | {latest['figure']}{mark} | `{latest['command']}` | {latest['commit']} | "
                     f"{describe(latest)} | {latest['date'][:10]} |")
        history += [f"- {r['what']}: {r['figure']} ({r['commit']}, {describe(r)}, {r['date'][:10]})" for r in found[:-1]]
    if history:
        lines += ["", "## Earlier results", "", *history]
    os.makedirs(os.path.dirname(PAGE), exist_ok=True)
    with open(PAGE + ".partial", "w") as file:
        file.write("\n".join(lines) + "\n")
    os.replace(PAGE + ".partial", PAGE)
    print(f"measure: wrote {os.path.relpath(PAGE, ROOT)} ({len(by_name)} benchmarks)", file=sys.stderr)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    runner = commands.add_parser("run", help="run the benchmarks into bench/measurements/DATE-COMMIT/")
    runner.add_argument("--sppkit", default=os.path.join(ROOT, "target", "release", "sppkit"))
    runner.add_argument("--build", default="release", help="the profile the binary was built with, for the record")
    runner.add_argument("--only", nargs="*", default=[], help="these benchmarks only (slow ones included)")
    runner.add_argument("--all", action="store_true", help="every benchmark, the slow ones included")
    runner.set_defaults(action=run)
    commands.add_parser("page", help="write docs/measurements.md").set_defaults(action=page)
    args = parser.parse_args()
    if args.command == "run" and not shutil.which(args.sppkit) and not os.path.exists(args.sppkit):
        sys.exit(f"measure: {args.sppkit}: no sppkit binary there (build it, or pass --sppkit)")
    args.action(args)


if __name__ == "__main__":
    main()
