#!/usr/bin/env python3
"""PyTorch anchor for `cargo run --release -p model --features autodiff --example conv_probe --
16 paper`: one convolution's forward and forward + backward time (best of N, milliseconds) in
PyTorch eager on the same CPU, with the machine's threads, at the paper network's first-stage
shapes (batch 16, full width, 240x240 input), the input requiring its gradient as in the probe.

Not part of pih: a measuring stick only (`pip install torch numpy`). Prints the probe's rows:
`<c_in>-><c_out> <size>px k<k>/<stride> | <fwd ms> | <fwd+bwd ms>`. Argument: the repetitions
(default 5).
"""
import os
import sys
import time

import torch

SHAPES = [(3, 64, 240, 7, 2, 3), (64, 64, 60, 3, 1, 1), (64, 128, 60, 3, 2, 1), (128, 128, 30, 3, 1, 1)]


def best_ms(conv, x, backward, reps):
    best = float("inf")
    for _ in range(reps):
        start = time.perf_counter()
        y = conv(x)
        if backward:
            y.sum().backward()
        best = min(best, (time.perf_counter() - start) * 1e3)
    return best


def main():
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    torch.set_num_threads(os.cpu_count() or 1)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    print("shape | torch fwd ms | torch fwd+bwd ms")
    for c_in, c_out, size, k, s, p in SHAPES:
        conv = torch.nn.Conv2d(c_in, c_out, k, s, p, bias=False)
        x = torch.randn(16, c_in, size, size, requires_grad=True)
        fwd = best_ms(conv, x, False, reps)
        both = best_ms(conv, x, True, reps)
        print(f"{c_in}->{c_out} {size}px k{k}/{s} | {fwd:.3f} | {both:.3f}")


if __name__ == "__main__":
    main()
