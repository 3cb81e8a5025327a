"""sppkit's recurrent denoising autoencoder (crates/denoise/src/model.rs) in
PyTorch: the same layers under the names `sppkit export` writes, so that
`load_state_dict` takes an exported model as it is.

Level l of the U-net works at 1/2^l of the input resolution. Encoder level 0
has two 3x3 convolutions, the others one; each is followed by a recurrent
block (Chaitanya et al. 2017, Figure 3): a1 = conv(x), a2 = conv(cat(a1, h)),
h' = conv(a2), whose output is both the skip connection and what is pooled.
The decoder upsamples (nearest, x2), concatenates the skip and applies two
convolutions; a linear convolution maps level 0 to RGB. Leaky ReLU (0.01)
follows every other convolution.
"""
import json

import torch
import torch.nn as nn
import torch.nn.functional as F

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


def from_safetensors(path):
    """The network `sppkit export` wrote to `path`, and the export's metadata."""
    from safetensors import safe_open
    from safetensors.torch import load_file

    with safe_open(path, framework="pt") as f:
        metadata = f.metadata()
    network = json.loads(metadata["network"])
    net = Denoiser(
        channels=int(metadata["input_channels"]),
        widths=network["encoder_widths"],
        bottleneck=network["bottleneck_width"],
        recurrent_convs=network["recurrent_convs"],
    )
    net.load_state_dict(load_file(path), strict=True)
    return net.eval(), metadata
