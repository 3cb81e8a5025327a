#!/usr/bin/env python3
"""The study's recurrent denoising autoencoder in PyTorch (CPU), timed on the
same shapes as `cargo bench -p denoise --bench step`: one training step
(forward + backward + Adam) at 4 crops x 7 frames x 128x128, and one
full-resolution inference frame with the recurrent state given.

    pip install ./python -r bench/requirements-torch.txt
    python3 bench/denoiser_step_pytorch.py [--steps N] [--frame SIZE] [--threads N]
"""
import argparse
import resource
import time

import torch

from sppkit.torch import Denoiser  # the network sppkit trains and exports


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
