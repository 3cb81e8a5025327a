#!/usr/bin/env python3
"""The study's recurrent denoising autoencoder in PyTorch (CPU), timed on the
same shapes as `cargo bench -p denoise --bench step`: one training step
(forward + backward + Adam) at 4 crops x 7 frames x 128x128, and one
full-resolution inference frame with the recurrent state given.

    pip install torch
    python3 bench/denoiser_step_pytorch.py [--steps N] [--frame SIZE] [--threads N]
"""
import argparse
import resource
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

WIDTHS = [32, 43, 57, 76, 101]
BOTTLENECK = 101


def conv(i, o):
    layer = nn.Conv2d(i, o, 3, padding=1)
    nn.init.kaiming_normal_(layer.weight, a=0.0, nonlinearity="relu")
    nn.init.zeros_(layer.bias)
    return layer


class Recurrent(nn.Module):
    def __init__(self, w):
        super().__init__()
        self.input = conv(w, w)
        self.mix = conv(2 * w, w)

    def forward(self, x, h):
        a1 = F.leaky_relu(self.input(x), 0.01)
        if h is None:
            h = torch.zeros_like(a1)
        return F.leaky_relu(self.mix(torch.cat([a1, h], 1)), 0.01)


class Denoiser(nn.Module):
    def __init__(self, channels=6):
        super().__init__()
        self.enc = nn.ModuleList()
        self.rec = nn.ModuleList()
        previous = channels
        for level, w in enumerate(WIDTHS):
            convs = [conv(previous, w)] + ([conv(w, w)] if level == 0 else [])
            self.enc.append(nn.ModuleList(convs))
            self.rec.append(Recurrent(w))
            previous = w
        self.bottleneck = conv(WIDTHS[-1], BOTTLENECK)
        self.dec = nn.ModuleList()
        below = BOTTLENECK
        for w in reversed(WIDTHS):
            self.dec.append(nn.ModuleList([conv(below + w, w), conv(w, w)]))
            below = w
        self.out = conv(WIDTHS[0], 3)

    def forward(self, x, hidden):
        skips = []
        for level, (convs, rec) in enumerate(zip(self.enc, self.rec)):
            for c in convs:
                x = F.leaky_relu(c(x), 0.01)
            x = rec(x, None if hidden is None else hidden[level])
            skips.append(x)
            x = F.max_pool2d(x, 2)
        x = F.leaky_relu(self.bottleneck(x), 0.01)
        for (a, b), skip in zip(self.dec, reversed(skips)):
            x = F.interpolate(x, scale_factor=2, mode="nearest")
            x = F.leaky_relu(a(torch.cat([x, skip], 1)), 0.01)
            x = F.leaky_relu(b(x), 0.01)
        return self.out(x), skips


def hdr_loss(x, y):
    return ((x - y) ** 2 / (x.detach().clamp_min(0) + 0.01) ** 2).mean()


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--frame", type=int, default=1024)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(1)
    net = Denoiser()
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-4, betas=(0.9, 0.99), eps=1e-8)
    inputs = [torch.rand(4, 6, 128, 128) for _ in range(7)]
    targets = [torch.rand(4, 3, 128, 128) for _ in range(7)]
    times = []
    for step in range(args.steps + 1):
        started = time.perf_counter()
        hidden = None
        loss = 0
        for x, y in zip(inputs, targets):
            out, hidden = net(x, hidden)
            loss = loss + hdr_loss(out, y)
        loss = loss / len(inputs)
        forward = time.perf_counter() - started
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if step > 0:
            times.append((forward, time.perf_counter() - started))
    mean = lambda i: sum(t[i] for t in times) / len(times)
    print(f"pytorch {torch.__version__}, {args.threads} threads")
    print(f"training step 4x7x128x128: {mean(1):.2f} s (forward {mean(0):.2f} s, backward + Adam {mean(1) - mean(0):.2f} s), mean of {args.steps}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak memory after training steps: {peak:.0f} MiB")
    with torch.no_grad():
        x = torch.rand(1, 6, args.frame, args.frame)
        _, hidden = net(x, None)
        started = time.perf_counter()
        net(x, hidden)
        print(f"inference {args.frame}x{args.frame} frame (recurrent state given): {time.perf_counter() - started:.2f} s")
    print(f"peak memory: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
