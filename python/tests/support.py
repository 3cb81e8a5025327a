"""What the package's tests share: the command line they compare against,
and where a check cannot run, a skip that fails in CI."""
import importlib
import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
CORNELL = REPO / "scenes" / "cornell-box"
SPPKIT = os.environ.get("SPPKIT", str(REPO / "target" / "release" / "sppkit"))


def cli(*args):
    result = subprocess.run([SPPKIT, *map(str, args), "--quiet"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return result.stdout


def render_cli(out, spp, seed, frames="0..2", size=24, scene=CORNELL):
    cli("render", "--scene", scene, "--width", size, "--height", size, "--spp", spp, "--seed", seed,
        "--frames", frames, "--out", out)


def dataset_cli(folder, spp, seed, frames="0..2", size=24, scene=CORNELL):
    """Renders frames and packs them into a data set at `folder`."""
    frames_folder = folder.parent / f"{folder.name}-frames"
    render_cli(frames_folder, spp, seed, frames=frames, size=size, scene=scene)
    cli("dataset", "build", "--frames", frames_folder, "--out", folder)
    return folder


def require(module):
    """The module, or a skip; where SPPKIT_NO_SKIPS is set (CI installs
    everything) a failure: bench/skips.py's rule."""
    try:
        return importlib.import_module(module)
    except ImportError as err:
        message = f"{module} is not installed ({err}; pip install -r bench/requirements.txt -r bench/requirements-torch.txt)"
        if os.environ.get("SPPKIT_NO_SKIPS"):
            pytest.fail(f"a check that must run here did not (SPPKIT_NO_SKIPS is set): {message}")
        pytest.skip(message)
