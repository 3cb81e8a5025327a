"""Runs every command of the ```sh blocks of README.md and docs/guide.md, so
that the documents stay true. `make test` runs it after the Rust tests.

    python3 bench/check_doc_commands.py --sppkit target/release/sppkit

Each document's blocks run in order, as a reader would run them, with bash
in a scratch folder of their own that sees the clone's scenes/, pipelines/
and bench/ (and fails if a command wrote into them). Three things differ from a reader's run, each said in
the output:

- Sizes are small: `sppkit` is a wrapper that lowers --width and --height to
  64, --spp, --reference-spp and --guides-spp to 4, --frames to 12 frames, a
  training configuration's epochs and steps to 2, and gives `specialize`
  2 training steps and 12 frames. At that size `specialize` may fairly
  judge its model no better than its input and exit with an error saying
  so; that counts as a pass.
- What would take hours or needs a cluster runs dry: `make` and `make
  PROFILE=... reproduce` run as `make -n` (which still generates the
  pipeline's Makefile with sppkit), and `sppkit pipeline slurm` as
  `--dry-run` (tests/slurm.rs submits the demo pipeline to a real Slurm).
  `make test` is the command running this check; `make install` installs
  into the scratch folder; `pip install` checks that the packages import
  (the clone's ./python is built and tested by test_python_package.py,
  which installs it into the folder `--python-package` names; the blocks
  see it there, as a reader does after `pip install ./python`).
- What a reader brings: `my-scene.glb` is Khronos's EmissiveStrengthTest and
  `CapsaicinTestMedia/sponza` AMD's Sponza, both from ../shared/scenes-ext;
  without ../shared the blocks that use them are skipped with a message (a
  failure where SPPKIT_NO_SKIPS is set, as in CI).
"""

import argparse
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOCUMENTS = ["README.md", "docs/guide.md"]
SHARED_SCENES = os.path.join(os.path.dirname(ROOT), "shared", "scenes-ext")
# What a reader brings, by the name the documents use: (path under ../shared/scenes-ext).
FIXTURES = {
    "my-scene.glb": "emissive-strength-test/glTF-Binary/EmissiveStrengthTest.glb",
    "CapsaicinTestMedia/sponza": "sponza-amd-capsaicin",
}
LINKED = ["scenes", "pipelines", "bench", "python"]
MAX_SIZE, MAX_SPP, MAX_FRAMES, STEPS = 64, 4, 12, 2
# The exit status of a bench script whose Python packages are missing.
MISSING_PACKAGES = 75
HONEST_VERDICT = "no better than its noisy input"
# A block that takes longer at these sizes is stuck.
BLOCK_SECONDS = 600


def blocks(document):
    """The ```sh blocks of a document, in order."""
    with open(os.path.join(ROOT, document), encoding="utf-8") as file:
        text = file.read()
    return re.findall(r"^```sh\n(.*?)^```", text, re.S | re.M)


def small_frames(value):
    start, end = (int(part) for part in value.split(".."))
    return f"{start}..{min(end, start + MAX_FRAMES)}"


def small_config(path):
    """A copy of a training configuration with at most STEPS epochs of STEPS steps."""
    with open(path) as file:
        text = file.read()
    for key in ("epochs", "batches_per_epoch"):
        text = re.sub(rf"^{key} = (\d+)", lambda m: f"{key} = {min(int(m.group(1)), STEPS)}", text, flags=re.M)
    small = path + ".small.toml"
    with open(small, "w") as file:
        file.write(text)
    return small


def sppkit_shim(real, args):
    """Runs `sppkit ARGS` at small sizes; what a reader would run, smaller."""
    args = list(args)
    limits = {"--width": MAX_SIZE, "--height": MAX_SIZE, "--spp": MAX_SPP, "--reference-spp": MAX_SPP,
              "--guides-spp": MAX_SPP}
    for i, arg in enumerate(args[:-1]):
        if arg in limits:
            args[i + 1] = str(min(int(args[i + 1]), limits[arg]))
        elif arg in ("--frames", "--validation-frames") and re.fullmatch(r"\d+\.\.\d+", args[i + 1]):
            args[i + 1] = small_frames(args[i + 1])
        elif arg == "--config" and args[0] == "train":
            args[i + 1] = small_config(args[i + 1])
    command = args[0] if args else ""
    if command == "specialize":
        for flag, value in (("--steps", str(STEPS)), ("--frames", f"0..{MAX_FRAMES}"),
                            ("--validation-frames", "0..4"), ("--width", str(MAX_SIZE)),
                            ("--height", str(MAX_SIZE)), ("--guides-spp", "2")):
            if flag not in args and not (flag == "--validation-frames" and "--validation-camera" not in args):
                args += [flag, value]
    if args[:2] == ["pipeline", "slurm"] and "--dry-run" not in args:
        print("check_doc_commands: `sppkit pipeline slurm` runs with --dry-run here", file=sys.stderr)
        args.append("--dry-run")
    done = subprocess.run([real, *args, "--quiet"], capture_output=True, text=True)
    sys.stdout.write(done.stdout)
    sys.stderr.write(done.stderr)
    if done.returncode != 0 and command == "specialize" and HONEST_VERDICT in done.stderr:
        print("check_doc_commands: at this size specialize judged its model no better than its input, and said so",
              file=sys.stderr)
        return 0
    return done.returncode


def relocated_pipeline(profile, out):
    """A copy of pipelines/PROFILE.toml that writes under `out` (its `out` key
    decides where a pipeline's files go; the Makefile's OUT where its rules go)."""
    with open(os.path.join(ROOT, "pipelines", f"{profile}.toml")) as file:
        text = file.read()
    text, count = re.subn(r'^out = ".*"$', f'out = "{out}/{profile}"', text, count=1, flags=re.M)
    if count != 1:
        sys.exit(f"check_doc_commands: pipelines/{profile}.toml has no `out = ...` line")
    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, f"{profile}.toml")
    with open(path, "w") as file:
        file.write(text)
    return path


def make_shim(make, scratch, args):
    """`make ...` as the documents give it, against the clone, into the scratch folder
    (`make` is the real one: the shim shadows it on the PATH)."""
    if "test" in args:
        print("check_doc_commands: `make test` is the command running this check", file=sys.stderr)
        return 0
    out = os.path.join(scratch, "out")
    profile = next((arg.split("=", 1)[1] for arg in args if arg.startswith("PROFILE=")), "demo")
    common = [f"OUT={out}", "BUILD=release", f"PIPELINE={relocated_pipeline(profile, out)}"]
    if "install" in args:
        command = [make, "-C", ROOT, *args, *common, f"PREFIX={os.path.join(scratch, 'prefix')}"]
    elif "clean" in args:
        command = [make, "-C", ROOT, *args, *common]
    else:
        print(f"check_doc_commands: `make {' '.join(args)}` runs as `make -n` here", file=sys.stderr)
        command = [make, "-n", "-C", ROOT, *args, *common]
    # The recipes run with the PATH the check started with, not the shims'.
    env = {**os.environ, "PATH": os.environ["CHECK_DOC_COMMANDS_PATH"]}
    if "-n" in command:
        # `make -n` does not read a Makefile it has just generated: generate
        # the pipeline's rules first, for real.
        rules = os.path.join(out, profile, "pipeline.mk")
        variables = [arg for arg in args if "=" in arg]
        generated = subprocess.run([make, "-C", ROOT, *variables, *common, rules], stdout=subprocess.DEVNULL, env=env)
        if generated.returncode != 0:
            return generated.returncode
    return subprocess.run(command, stdout=subprocess.DEVNULL, env=env).returncode


def project_names(arg):
    """The modules `pip install FOLDER[EXTRAS]` of a project of the clone
    brings (the package itself, which bench/test_python_package.py built,
    and its extras' requirements), or None where `arg` is not such a folder."""
    folder, _, extras = arg.partition("[")
    pyproject = os.path.join(folder, "pyproject.toml")
    if not os.path.isfile(pyproject):
        return None
    import tomllib

    with open(pyproject, "rb") as file:
        project = tomllib.load(file)["project"]
    optional = project.get("optional-dependencies", {})
    extra_names = [re.split(r"[<>=~\[; ]", requirement)[0]
                   for extra in filter(None, extras.rstrip("]").split(",")) for requirement in optional[extra.strip()]]
    return [project["name"], *extra_names]


def pip_shim(args):
    """`pip install ...`: checks that what it names is importable."""
    if not args or args[0] != "install":
        print(f"check_doc_commands: pip {' '.join(args)}: only `pip install` is expected", file=sys.stderr)
        return 1
    names = []
    rest = args[1:]
    for i, arg in enumerate(rest):
        if arg == "-r":
            with open(rest[i + 1]) as file:
                names += [re.split(r"[<>=~\[; ]", line.strip())[0] for line in file
                          if line.strip() and not line.startswith("#")]
        elif project_names(arg) is not None:
            names += project_names(arg)
        elif not arg.startswith("-") and (i == 0 or rest[i - 1] != "-r"):
            names.append(arg)
    modules = {"scikit-image": "skimage", "pyoidn": "pyoidn", "OpenEXR": "OpenEXR"}
    missing = [n for n in names if subprocess.run([sys.executable, "-c", f"import {modules.get(n, n)}"],
                                                  capture_output=True).returncode != 0]
    if missing:
        print(f"check_doc_commands: not installed: {', '.join(missing)}", file=sys.stderr)
        return MISSING_PACKAGES
    print(f"check_doc_commands: installed: {', '.join(names)}", file=sys.stderr)
    return 0


def write_shims(folder, sppkit, scratch):
    os.makedirs(folder)
    me = os.path.abspath(__file__)
    make = shutil.which("make")
    if make is None:
        sys.exit("check_doc_commands: no make on the PATH")
    for name, rest in (("sppkit", f"--shim sppkit --sppkit {shlex.quote(sppkit)}"),
                       ("make", f"--shim make {shlex.quote(make)} {shlex.quote(scratch)}"),
                       ("pip", "--shim pip")):
        path = os.path.join(folder, name)
        with open(path, "w") as file:
            file.write(f"#!/bin/sh\nexec {shlex.quote(sys.executable)} {shlex.quote(me)} {rest} -- \"$@\"\n")
        os.chmod(path, 0o755)


def linked_state():
    """What git sees in the folders the scratch folder links to, ignored files included."""
    return subprocess.run(["git", "status", "--porcelain", "--ignored", "--", *LINKED], cwd=ROOT, check=True,
                          capture_output=True, text=True).stdout


def run_document(document, sppkit, python_package):
    """Runs the document's blocks in order; (passed, skipped, failed) counts."""
    passed = skipped = failed = 0
    before = linked_state()
    with tempfile.TemporaryDirectory(prefix="sppkit-docs-") as scratch:
        for name in LINKED:
            os.symlink(os.path.join(ROOT, name), os.path.join(scratch, name))
        for name, source in FIXTURES.items():
            if os.path.exists(os.path.join(SHARED_SCENES, source)):
                os.makedirs(os.path.dirname(os.path.join(scratch, name)) or scratch, exist_ok=True)
                os.symlink(os.path.join(SHARED_SCENES, source), os.path.join(scratch, name))
        shims = os.path.join(scratch, ".shims")
        write_shims(shims, sppkit, scratch)
        env = {**os.environ, "PATH": shims + os.pathsep + os.environ["PATH"],
               "CHECK_DOC_COMMANDS_PATH": os.environ["PATH"], "PYTHONDONTWRITEBYTECODE": "1"}
        if python_package:
            env["PYTHONPATH"] = os.pathsep.join(filter(None, [python_package, os.environ.get("PYTHONPATH")]))
        for number, block in enumerate(blocks(document), 1):
            label = f"{document}, block {number} ({block.splitlines()[0][:60]})"
            needs = [name for name in FIXTURES if name in block and not os.path.exists(os.path.join(scratch, name))]
            if needs:
                print(f"SKIP {label}: needs {', '.join(needs)} from ../shared/scenes-ext")
                skipped += 1
                continue
            started = time.monotonic()
            try:
                done = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=scratch, env=env,
                                      capture_output=True, text=True, timeout=BLOCK_SECONDS)
            except subprocess.TimeoutExpired as expired:
                print(f"FAIL {label}: still running after {BLOCK_SECONDS} s\n{expired.stderr or ''}")
                failed += 1
                continue
            seconds = time.monotonic() - started
            if done.returncode == 0:
                print(f"ok   {label} ({seconds:.0f} s)")
                passed += 1
            elif done.returncode == MISSING_PACKAGES:
                print(f"SKIP {label}: Python packages missing\n{done.stderr[-500:]}")
                skipped += 1
            else:
                print(f"FAIL {label} (exit {done.returncode}):\n{done.stdout[-1500:]}{done.stderr[-3000:]}")
                failed += 1
            if linked_state() != before:
                print(f"FAIL {label}: it wrote into the clone's {', '.join(LINKED)}:\n{linked_state()}")
                return passed, skipped, failed + 1
    return passed, skipped, failed


def main():
    if len(sys.argv) > 2 and sys.argv[1] == "--shim":
        shim, rest = sys.argv[2], sys.argv[3:]
        options, args = rest[:rest.index("--")], rest[rest.index("--") + 1:]
        if shim == "sppkit":
            sys.exit(sppkit_shim(options[1], args))
        if shim == "make":
            sys.exit(make_shim(options[0], options[1], args))
        sys.exit(pip_shim(args))
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sppkit", required=True, help="the sppkit binary the commands run")
    parser.add_argument("--only", choices=DOCUMENTS, help="one document")
    parser.add_argument("--python-package", help="where the Python package is installed "
                        "(bench/test_python_package.py --site)")
    args = parser.parse_args()
    sppkit = os.path.abspath(args.sppkit)
    python_package = args.python_package and os.path.abspath(args.python_package)
    totals = [0, 0, 0]
    for document in [args.only] if args.only else DOCUMENTS:
        for i, count in enumerate(run_document(document, sppkit, python_package)):
            totals[i] += count
    passed, skipped, failed = totals
    print(f"check_doc_commands: {passed} blocks ran, {skipped} skipped, {failed} failed")
    if failed or (skipped and os.environ.get("SPPKIT_NO_SKIPS")):
        sys.exit(1)


if __name__ == "__main__":
    main()
