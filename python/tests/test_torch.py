"""sppkit.torch against the command line: a model `sppkit export` wrote
denoises in PyTorch as `sppkit denoise` does, and a bad file is refused."""
import subprocess
import sys

import numpy as np
import pytest

import sppkit
from support import REPO, cli, dataset_cli, require

COURTYARD = REPO / "scenes" / "courtyard"
BASE_MODEL = REPO / "models" / "base"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    require("torch")
    require("safetensors")
    folder = tmp_path_factory.mktemp("exported")
    cli("export", "--model", BASE_MODEL, "--out", folder / "model.safetensors")
    return folder / "model.safetensors"


def test_the_shipped_model_denoises_in_pytorch_as_in_sppkit(exported, tmp_path):
    import sppkit.torch

    noisy = dataset_cli(tmp_path / "noisy", 1, 1, frames="0..4", size=64, scene=COURTYARD)
    cli("denoise", "--model", BASE_MODEL, "--input", noisy, "--out", tmp_path / "sppkit")
    model = sppkit.torch.load_model(exported)
    assert model.features == "color-normal" and not model.refines and not model.training
    frames = list(sppkit.torch.denoise_dataset(model, noisy))
    assert len(frames) == 4
    largest = 0.0
    for frame, ours in enumerate(frames):
        theirs = sppkit.read_image(tmp_path / "sppkit" / f"frame_{frame:05d}.exr")
        assert ours.shape == theirs.shape == (64, 64, 3)
        # Relative above 1% of white, absolute below: float32 sums in another order.
        largest = max(largest, float(np.max(np.abs(ours - theirs) / np.maximum(np.abs(theirs), 0.01))))
    assert largest <= 1e-4, f"PyTorch's output differs from sppkit's by {largest:.2e} relative"


def test_the_denoising_script_writes_what_the_package_computes_and_keeps_its_output(exported, tmp_path):
    import sppkit.torch

    noisy = dataset_cli(tmp_path / "noisy", 1, 3, frames="0..2", size=32, scene=COURTYARD)
    out = tmp_path / "outputs.npy"
    script = [sys.executable, REPO / "bench" / "denoise_pytorch.py", "--model", exported, "--input", noisy,
              "--out", out]
    first = subprocess.run(script, capture_output=True, text=True)
    assert first.returncode == 0, first.stderr
    expected = np.stack(list(sppkit.torch.denoise_dataset(sppkit.torch.load_model(exported), noisy)))
    assert np.array_equal(np.load(out), expected)
    again = subprocess.run(script, capture_output=True, text=True)
    assert again.returncode != 0 and "refusing to replace it" in again.stderr
    assert np.array_equal(np.load(out), expected)


def test_a_file_sppkit_did_not_export_is_refused(exported, tmp_path):
    import safetensors.torch
    import sppkit.torch
    import torch

    other = tmp_path / "other.safetensors"
    safetensors.torch.save_file({"weight": torch.zeros(2)}, other)
    with pytest.raises(ValueError, match="not a model `sppkit export` wrote"):
        sppkit.torch.load_model(other)
