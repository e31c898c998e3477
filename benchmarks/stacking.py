"""Batched matmuls (peglab.learning.replicas.StackedMLP) vs vmap of functional_call (StackedModule) for a group's MLP:
forward + backward of one minibatch per seed, K seeds, one thread; medians of repeated timings, as ratios.

    .venv/bin/python benchmarks/stacking.py [--k 5] [--rows 512]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from peglab.learning.nets import ConcatMLP
from peglab.learning.replicas import StackedMLP, StackedModule


def timed(module, x, reps):
    out = []
    for _ in range(reps):
        t = time.perf_counter()
        module(x).square().sum().backward()
        out.append(time.perf_counter() - t)
    return statistics.median(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--k", type=int, default=5)
    ap.add_argument("--rows", type=int, default=512)
    ap.add_argument("--reps", type=int, default=200)
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"K={args.k} rows={args.rows} per seed, forward+backward, median of {args.reps}")
    for width in (32, 256, 512):
        solos = [ConcatMLP(4, 2, width, 3, "tanh", "orthogonal", 0.01) for _ in range(args.k)]
        x = torch.randn(args.k * args.rows, 4)
        bmm, vm = StackedMLP(solos), StackedModule(solos)
        assert torch.allclose(bmm(x), vm(x), atol=1e-6)
        for m in (bmm, vm):
            timed(m, x, 10)
        t_bmm, t_vm = timed(bmm, x, args.reps), timed(vm, x, args.reps)
        print(f"3x{width}: baddbmm {1e3 * t_bmm:.3f} ms, vmap {1e3 * t_vm:.3f} ms, vmap/baddbmm {t_vm / t_bmm:.2f}")


if __name__ == "__main__":
    main()
