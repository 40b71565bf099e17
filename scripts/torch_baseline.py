#!/usr/bin/env python3
"""PyTorch anchor for `cargo bench -p train --bench train_loop`: training steps per second of
the network shapes pih trains, in PyTorch eager on the same CPU, with the same threads.

Not part of pih: a measuring stick only (`pip install torch numpy`). The network is pih's late
fusion (docs/SPEC.md §4): two torchvision-layout ResNet-18 backbones (RGB, 3 planes; depth,
1 plane) at a width multiplier on 64-128-256-512, their pooled features concatenated, two linear
heads (16 angle and 16 radius bins), a cross-entropy per head against soft labels, Adam. Random
inputs and labels: the step's arithmetic, not the data loader (the pih rows include their loader,
whose wait the bench prints; it is ~1-2 % on the quick-start shape).

Prints `<case> | <batch> | <input> | torch <version> eager | <samples/s>` rows, the bench's
format. Arguments: `case:width:input:batch:steps` (default: the two cases of the bench).
"""
import sys
import time

import torch
from torch import nn

THREADS = int(sys.argv[1]) if len(sys.argv) > 1 and sys.argv[1].isdigit() else None


class Block(nn.Module):
    def __init__(self, cin, cout, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.down = None
        if stride != 1 or cin != cout:
            self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        identity = x if self.down is None else self.down(x)
        out = torch.relu(self.bn1(self.conv1(x)))
        return torch.relu(self.bn2(self.conv2(out)) + identity)


class Backbone(nn.Module):
    def __init__(self, cin, widths):
        super().__init__()
        w1, w2, w3, w4 = widths
        self.stem = nn.Sequential(nn.Conv2d(cin, w1, 7, 2, 3, bias=False), nn.BatchNorm2d(w1),
                                  nn.ReLU(), nn.MaxPool2d(3, 2, 1))
        layers, c = [], w1
        for width, stride in [(w1, 1), (w2, 2), (w3, 2), (w4, 2)]:
            layers += [Block(c, width, stride), Block(width, width, 1)]
            c = width
        self.layers = nn.Sequential(*layers)

    def forward(self, x):
        return torch.flatten(nn.functional.adaptive_avg_pool2d(self.layers(self.stem(x)), 1), 1)


class Late(nn.Module):
    def __init__(self, width):
        super().__init__()
        widths = [max(1, round(w * width)) for w in (64, 128, 256, 512)]
        self.rgb, self.depth = Backbone(3, widths), Backbone(1, widths)
        self.angle = nn.Linear(2 * widths[3], 16)
        self.radius = nn.Linear(2 * widths[3], 16)

    def forward(self, x):
        f = torch.cat([self.rgb(x[:, :3]), self.depth(x[:, 3:])], 1)
        return self.angle(f), self.radius(f)


def samples_per_s(width, size, batch, steps):
    torch.manual_seed(0)
    net = Late(width)
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    x = torch.randn(batch, 4, size, size)
    ya = torch.softmax(torch.randn(batch, 16), 1)
    yr = torch.softmax(torch.randn(batch, 16), 1)

    def step():
        opt.zero_grad(set_to_none=True)
        a, r = net(x)
        loss = nn.functional.cross_entropy(a, ya) + nn.functional.cross_entropy(r, yr)
        loss.backward()
        opt.step()

    for _ in range(3):  # warm-up: allocator, oneDNN primitives
        step()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return steps * batch / (time.perf_counter() - start)


def main():
    if THREADS:
        torch.set_num_threads(THREADS)
    cases = [a for a in sys.argv[1:] if ":" in a] or [
        "quickstart:0.25:64:32:40",
        "paper medical_pipe_late:1.0:240:16:4",
    ]
    for case in cases:
        label, width, size, batch, steps = case.split(":")
        rate = samples_per_s(float(width), int(size), int(batch), int(steps))
        print(f"{label} | {batch} | {size}x{size} | torch {torch.__version__} eager, "
              f"{torch.get_num_threads()} threads | {rate:.2f}", flush=True)


if __name__ == "__main__":
    main()
