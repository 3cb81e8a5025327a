"""sppkit's recurrent denoising autoencoder in PyTorch: the same layers under
the names ``sppkit export`` writes, so that ``load_model`` takes an exported
model as it is, and ``denoise_dataset`` runs it the way ``sppkit denoise``
does. Needs ``torch`` and ``safetensors`` (``pip install torch
safetensors``), which ``import sppkit`` alone does not.

Level l of the U-net works at 1/2^l of the input resolution. Encoder level 0
has two 3x3 convolutions, the others one; each is followed by a recurrent
block (Chaitanya et al. 2017, Figure 3): a1 = conv(x), a2 = conv(cat(a1, h)),
h' = conv(a2), whose output is both the skip connection and what is pooled.
The decoder upsamples (nearest, x2), concatenates the skip and applies two
convolutions; a linear convolution maps level 0 to RGB. Leaky ReLU (0.01)
follows every other convolution.
"""
import json
import math
import os
from typing import Iterator, Optional

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from . import demodulate

STUDY_WIDTHS = [32, 43, 57, 76, 101]
STUDY_BOTTLENECK = 101
SLOPE = 0.01


def conv(i, o, bias=True):
    layer = nn.Conv2d(i, o, 3, padding=1, bias=bias)
    nn.init.kaiming_normal_(layer.weight, a=0.0, nonlinearity="relu")
    if bias:
        nn.init.zeros_(layer.bias)
    return layer


class Recurrent(nn.Module):
    def __init__(self, w, convs_after_mix):
        super().__init__()
        self.input = conv(w, w)
        self.mix = conv(2 * w, w)
        self.after = conv(w, w) if convs_after_mix == 2 else None

    def forward(self, x, h):
        a1 = F.leaky_relu(self.input(x), SLOPE)
        if h is None:
            h = torch.zeros_like(a1)
        a2 = F.leaky_relu(self.mix(torch.cat([a1, h], 1)), SLOPE)
        return a2 if self.after is None else F.leaky_relu(self.after(a2), SLOPE)


class Denoiser(nn.Module):
    def __init__(self, channels=6, widths=STUDY_WIDTHS, bottleneck=STUDY_BOTTLENECK, recurrent_convs=2):
        super().__init__()
        self.enc = nn.ModuleList()
        self.rec = nn.ModuleList()
        previous = channels
        for level, w in enumerate(widths):
            convs = [conv(previous, w)] + ([conv(w, w)] if level == 0 else [])
            self.enc.append(nn.ModuleList(convs))
            self.rec.append(Recurrent(w, recurrent_convs))
            previous = w
        self.bottleneck = conv(widths[-1], bottleneck)
        self.dec = nn.ModuleList()
        below = bottleneck
        for w in reversed(widths):
            self.dec.append(nn.ModuleList([conv(below + w, w), conv(w, w)]))
            below = w
        self.out = conv(widths[0], 3)

    def forward(self, x, hidden):
        """One frame [batch, channels, H, W] (H and W multiples of 2^levels)
        and the previous frame's recurrent states (None at the first frame);
        returns the RGB output and this frame's states."""
        skips = []
        for level, (convs, rec) in enumerate(zip(self.enc, self.rec)):
            for c in convs:
                x = F.leaky_relu(c(x), SLOPE)
            x = rec(x, None if hidden is None else hidden[level])
            skips.append(x)
            x = F.max_pool2d(x, 2)
        x = F.leaky_relu(self.bottleneck(x), SLOPE)
        for (a, b), skip in zip(self.dec, reversed(skips)):
            x = F.interpolate(x, scale_factor=2, mode="nearest")
            x = F.leaky_relu(a(torch.cat([x, skip], 1)), SLOPE)
            x = F.leaky_relu(b(x), SLOPE)
        return self.out(x), skips


class ExportedDenoiser(Denoiser):
    """A network ``sppkit export`` wrote, with what its metadata says about
    its input and output: ``features`` (as the training configuration names
    them), ``input_exponent`` (colour goes in as radiance to this power),
    ``predicts_nonlinear`` (its output is in that domain too),
    ``size_multiple`` (frame sides are padded up to a multiple of it) and,
    for a network that refines another denoiser's output, the bound
    ``max_log_refinement`` of its log scale factor."""

    def __init__(self, metadata: dict):
        network = json.loads(metadata["network"])
        super().__init__(channels=int(metadata["input_channels"]), widths=network["encoder_widths"],
                         bottleneck=network["bottleneck_width"], recurrent_convs=network["recurrent_convs"])
        self.metadata = metadata
        self.features = network.get("features", "color-normal")
        self.input_exponent = float(metadata["input_color_exponent"])
        self.predicts_nonlinear = metadata["predicts_nonlinear"] == "true"
        self.size_multiple = int(metadata["size_multiple"])
        self.max_log_refinement = float(metadata.get("max_log_refinement", math.log(2.0)))

    @property
    def refines(self) -> bool:
        """Whether the output scales another denoiser's (a data set's
        ``prefiltered.npy``) rather than being the radiance itself."""
        return self.features == "prefiltered-color-normal-albedo"

    def prediction(self, x: torch.Tensor, output: torch.Tensor) -> torch.Tensor:
        """The prediction for network input ``x`` from the network's
        ``output``: the output itself, or for a refining network the
        prefiltered radiance (the first three input channels) times
        exp(output) within the bound."""
        if not self.refines:
            return output
        prefiltered = x[:, :3] ** (1.0 / self.input_exponent)
        return prefiltered * torch.exp(output.clamp(-self.max_log_refinement, self.max_log_refinement))


def load_model(path: "os.PathLike | str") -> ExportedDenoiser:
    """The network in a ``.safetensors`` file of ``sppkit export``, with
    every tensor's name and shape checked, in evaluation mode."""
    from safetensors import safe_open
    from safetensors.torch import load_file

    path = os.fspath(path)
    with safe_open(path, framework="pt") as f:
        metadata = f.metadata() or {}
    if metadata.get("format") != "sppkit denoiser":
        raise ValueError(f"{path}: not a model `sppkit export` wrote (its metadata has no format 'sppkit denoiser')")
    net = ExportedDenoiser(metadata)
    net.load_state_dict(load_file(path), strict=True)
    return net.eval()


def denoise_dataset(model: ExportedDenoiser, folder: "os.PathLike | str",
                    frames: Optional[range] = None) -> Iterator[np.ndarray]:
    """Runs ``model`` over a data set folder's frames in order, the recurrent
    state carried, the way ``sppkit denoise`` does: colour de-modulated by
    the albedo and raised to the input exponent, the features as they are,
    edges padded by repeating the last row and column, the output
    re-modulated by the albedo and negative radiance raised to zero. Yields
    one radiance frame ``[height, width, 3]`` float32 at a time."""
    folder = os.fspath(folder)
    with open(os.path.join(folder, "manifest.json")) as f:
        epsilon = float(json.load(f)["demodulation_epsilon"])
    names = (["prefiltered"] if model.refines else []) + ["color", "albedo", "normal"]
    arrays = {name: np.load(os.path.join(folder, f"{name}.npy"), mmap_mode="r") for name in names}
    count, height, width, _ = arrays["color"].shape
    multiple = model.size_multiple
    padded = (-(-height // multiple) * multiple, -(-width // multiple) * multiple)
    exponent = np.float32(model.input_exponent)
    hidden = None
    with torch.no_grad():
        for t in frames if frames is not None else range(count):
            albedo = np.asarray(arrays["albedo"][t], dtype=np.float32)

            def radiance_in(name):
                return np.maximum(demodulate(arrays[name][t], albedo, epsilon), 0) ** exponent

            # The buffers in the order of the Rust crate's Features::planes.
            planes = [radiance_in("color"), arrays["normal"][t]]
            if model.features != "color-normal":
                planes.append(albedo)
            if model.refines:
                planes.insert(0, radiance_in("prefiltered"))
            x = np.concatenate([np.asarray(plane, dtype=np.float32) for plane in planes], axis=2)
            x = np.pad(x, ((0, padded[0] - height), (0, padded[1] - width), (0, 0)), mode="edge")
            x = torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))[None]
            output, hidden = model(x, hidden)
            out = model.prediction(x, output)[0].numpy().transpose(1, 2, 0)[:height, :width]
            if model.predicts_nonlinear:
                out = np.maximum(out, 0) ** np.float32(1 / model.input_exponent)
            # Radiance is not negative: sppkit raises a linear layer's negative outputs to zero.
            yield np.maximum(out * (albedo + np.float32(epsilon)), np.float32(0))
