"""Forward time of the Stage I hypergraph denoiser on CPU (not a test).

Usage: python tests/bench_assignment_denoiser.py [threads] [--compile]
Random hypergraphs at Shelf scale (5 views x 4 nodes, 500 edges) and at 31 views
(6 nodes each, 5000 edges); eval mode, inference mode, layout built once.
"""
import sys
import time

import torch

from dispose.assignment.denoiser import DenoiserConfig, HypergraphDenoiser, HypergraphLayout
from dispose.assignment.types import DUSTBIN


def graph(V, n, E, p_real):
    local = torch.randint(0, n, (E, V))
    keep = torch.rand(E, V) < p_real
    keep[~keep.any(1), 0] = True
    g = local + torch.arange(V) * n
    return torch.where(keep, g, torch.full_like(g, DUSTBIN)), V * n


def bench(name, V, n, E, p_real, cfg, reps=30, compile_=False):
    edges, M = graph(V, n, E, p_real)
    model = HypergraphDenoiser(cfg).eval()
    if compile_:
        model = torch.compile(model, dynamic=False)
    t0 = time.perf_counter()
    layout = HypergraphLayout.build(edges, M)
    t_layout = time.perf_counter() - t0
    feat, x, z = torch.randn(M, cfg.node_in_dim), torch.rand(E) * 0.1, torch.rand(E)
    t, ab = torch.tensor([500]), torch.tensor([0.3])
    with torch.inference_mode():
        for _ in range(3):
            model(feat, layout, x, z, t, alpha_bar_t=ab)
        ts = []
        c0 = time.process_time()
        for _ in range(reps):
            t0 = time.perf_counter()
            model(feat, layout, x, z, t, alpha_bar_t=ab)
            ts.append(time.perf_counter() - t0)
        cpu = (time.process_time() - c0) / reps
    ts.sort()
    print(f"{name:38s} V={V:2d} M={M:4d} E={E:5d} I={layout.inc_node.numel():6d}  "
          f"wall median {1e3 * ts[len(ts) // 2]:7.2f} ms min {1e3 * ts[0]:7.2f} ms | "
          f"cpu/call {1e3 * cpu:7.2f} ms | layout {1e3 * t_layout:.2f} ms")


def main():
    torch.set_num_threads(int(sys.argv[1]) if len(sys.argv) > 1 and sys.argv[1].isdigit() else 2)
    torch.manual_seed(0)
    rel, noglob = DenoiserConfig(), DenoiserConfig(global_edge_attention=False)
    for cfg, tag in ((rel, "release"), (noglob, "release, no global attn"), (DenoiserConfig.paper(), "paper 256x4")):
        bench(f"Shelf-scale {tag}", 5, 4, 500, 0.5, cfg)
    for cfg, tag in ((rel, "release"), (noglob, "release, no global attn")):
        bench(f"31-view {tag}", 31, 6, 5000, 0.1, cfg, reps=10)
    if "--compile" in sys.argv:
        bench("Shelf-scale release torch.compile", 5, 4, 500, 0.5, rel, compile_=True)


if __name__ == "__main__":
    main()
