"""Trains a small PyTorch denoiser on sppkit's demo data sets, the study's way
without clean images: Noise2Noise, a 1 spp render of the courtyard as input
and an independent 1 spp render of the same frames as target. `make` makes
the data sets.

    pip install ./python torch
    python3 examples/train_pytorch.py
"""
import argparse

import torch

import sppkit

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--input", default="out/demo/data/courtyard-1spp-a")
parser.add_argument("--target", default="out/demo/data/courtyard-1spp-b")
parser.add_argument("--steps", type=int, default=200)
args = parser.parse_args()

# The crops `sppkit train --config` reads for seed 1: [batch, frames, channels, 32, 32].
data = sppkit.Dataset((args.input, args.target), target="noisy", batches=args.steps, crop=32, frames=4, seed=1)
loader = torch.utils.data.DataLoader(data, batch_size=data.batch_size, num_workers=2)
torch.manual_seed(1)
net = torch.nn.Sequential(torch.nn.Conv2d(data.channels, 32, 3, padding=1), torch.nn.ReLU(),
                          torch.nn.Conv2d(32, 32, 3, padding=1), torch.nn.ReLU(), torch.nn.Conv2d(32, 3, 3, padding=1))
optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
for step, (inputs, target) in enumerate(loader):
    # This network sees each frame alone; a recurrent one would walk the frames axis.
    output = net(inputs.flatten(0, 1))
    # L2 against a noisy target has the clean image as its minimum (Noise2Noise).
    loss = torch.nn.functional.mse_loss(output, target.flatten(0, 1))
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    print(f"step {step + 1}: loss {loss.item():.5f}")
