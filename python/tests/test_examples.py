"""The examples run as their documents say, from the repository's root: the
PyTorch training example lowers its loss on a Noise2Noise pair like the demo
profile's, and the notebook-style one plots a scene's layers."""
import os
import re
import subprocess
import sys

from support import REPO, dataset_cli, require

COURTYARD = REPO / "scenes" / "courtyard"


def run_example(name, *args):
    environment = dict(os.environ, MPLBACKEND="Agg")
    result = subprocess.run([sys.executable, REPO / "examples" / name, *map(str, args)], cwd=REPO,
                            capture_output=True, text=True, env=environment)
    assert result.returncode == 0, result.stderr
    return result.stdout


def test_the_pytorch_example_lowers_its_loss_on_a_noise2noise_pair(tmp_path):
    require("torch")
    # The demo profile's courtyard pair (1 spp, seeds 3 and 4), fewer frames.
    noisy_a = dataset_cli(tmp_path / "a", 1, 3, frames="0..8", size=64, scene=COURTYARD)
    noisy_b = dataset_cli(tmp_path / "b", 1, 4, frames="0..8", size=64, scene=COURTYARD)
    output = run_example("train_pytorch.py", "--input", noisy_a, "--target", noisy_b, "--steps", 60)
    losses = [float(value) for value in re.findall(r"step \d+: loss ([0-9.e+-]+)", output)]
    assert len(losses) == 60, output
    first, last = sum(losses[:10]) / 10, sum(losses[-10:]) / 10
    print(f"mean loss of the first 10 steps {first:.4f}, of the last 10 {last:.4f}")
    assert last < 0.8 * first, f"the loss did not fall: {first:.4f} -> {last:.4f}"


def test_the_notebook_example_plots_the_layers(tmp_path):
    require("matplotlib")
    figure = tmp_path / "layers.png"
    output = run_example("render_layers.py", figure)
    assert "frame 2/2" in output and "mean de-modulated" in output
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
