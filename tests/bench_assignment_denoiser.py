"""Forward time of the Stage I hypergraph denoiser on CPU (not a test).

Usage: python tests/bench_assignment_denoiser.py [threads] [--compile] [--stage1 [E]]
Random hypergraphs at Shelf scale (5 views x 4 nodes, 500 edges) and at 31 views
(6 nodes each, 5000 edges); eval mode, inference mode, layout built once.
``--stage1``: per-frame Stage I sampling cost (10 projected DDIM steps: 10 denoiser
calls from one :class:`StaticCache` + 22 sparse Sinkhorn projections on one plan) of
B = 1, 8, 32 Shelf-scale frames (E edges each, default 500) batched as one flat edge
list, for the fast, CPU-96 and release presets; prints ``/proc/loadavg`` first.
"""
import sys
import time

import torch

from dispose.assignment.denoiser import DenoiserConfig, HypergraphDenoiser, HypergraphLayout
from dispose.assignment.diffusion import DiffusionConfig, cosine_alpha_bar, ddim_sample
from dispose.assignment.sinkhorn import EdgeSupport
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


def frames(B, V, n, E, p_real):
    """B random frames as (support with local ids, layout with global ids)."""
    local, glob, batch = [], [], []
    for b in range(B):
        g, M = graph(V, n, E, p_real)
        loc = torch.where(g >= 0, g - torch.arange(V) * n, g)
        local.append(loc)
        glob.append(torch.where(g >= 0, g + b * M, g))
        batch.append(torch.full((E,), b))
    eb = torch.cat(batch)
    support = EdgeSupport.create(torch.cat(local), torch.full((B, V), n), eb)
    layout = HypergraphLayout.build(torch.cat(glob), B * V * n, eb, torch.arange(B).repeat_interleave(V * n), B)
    return support, layout


def bench_stage1(name, cfg, B, E, reps=3, use_cache=True):
    """ms per frame of one ddim_sample run (denoiser part and the rest: Sinkhorn + DDIM arithmetic)."""
    support, layout = frames(B, 5, 4, E, 0.5)
    model = HypergraphDenoiser(cfg).eval()
    alpha_bar = cosine_alpha_bar(1000).float()
    feat, cue = torch.randn(layout.num_nodes, cfg.node_in_dim), torch.rand(layout.num_edges)
    best = None
    with torch.inference_mode():
        for _ in range(reps + 1):
            spent = [0.0]
            t0 = time.perf_counter()
            cache = model.precompute(feat, layout, cue) if use_cache else None
            t_cache = time.perf_counter() - t0

            def denoise_fn(x_t, t):
                s = time.perf_counter()
                tt = torch.full((B,), int(t))
                out = model(feat, layout, x_t, cue, tt, alpha_bar_t=alpha_bar[tt], cache=cache)
                spent[0] += time.perf_counter() - s
                return out

            t1 = time.perf_counter()
            ddim_sample(denoise_fn, support, DiffusionConfig())
            total = time.perf_counter() - t1 + t_cache
            row = (1e3 * total / B, 1e3 * (spent[0] + t_cache) / B, 1e3 * (total - spent[0] - t_cache) / B)
            best = row if best is None or row[0] < best[0] else best
    print(f"{name:34s} B={B:2d} E/frame={E}  total {best[0]:7.2f} ms/frame | denoiser (10 calls + cache) "
          f"{best[1]:7.2f} | sinkhorn+ddim {best[2]:6.2f}")


def main_stage1(E):
    print("loadavg:", open("/proc/loadavg").read().strip(), "| threads:", torch.get_num_threads())
    presets = ((DenoiserConfig.fast(), "fast d64"), (DenoiserConfig.fast(32, 32), "fast d32"),
               (DenoiserConfig(node_in_dim=96, d_model=96, global_edge_attention=False), "cpu-96 (joint)"),
               (DenoiserConfig(), "release"))
    for cfg, tag in presets:
        for B in (1, 8, 32):
            if tag == "release" and B == 32:
                continue  # ~seconds per frame: not the target
            bench_stage1(tag, cfg, B, E)
    bench_stage1("fast d64, no cache", DenoiserConfig.fast(), 8, E, use_cache=False)


def main():
    torch.set_num_threads(int(sys.argv[1]) if len(sys.argv) > 1 and sys.argv[1].isdigit() else 2)
    torch.manual_seed(0)
    if "--stage1" in sys.argv:
        i = sys.argv.index("--stage1")
        main_stage1(int(sys.argv[i + 1]) if len(sys.argv) > i + 1 and sys.argv[i + 1].isdigit() else 500)
        return
    rel, noglob = DenoiserConfig(), DenoiserConfig(global_edge_attention=False)
    for cfg, tag in ((rel, "release"), (noglob, "release, no global attn"), (DenoiserConfig.paper(), "paper 256x4"),
                     (DenoiserConfig.fast(192), "fast d64 (uncached call)")):
        bench(f"Shelf-scale {tag}", 5, 4, 500, 0.5, cfg)
    for cfg, tag in ((rel, "release"), (noglob, "release, no global attn")):
        bench(f"31-view {tag}", 31, 6, 5000, 0.1, cfg, reps=10)
    if "--compile" in sys.argv:
        bench("Shelf-scale release torch.compile", 5, 4, 500, 0.5, rel, compile_=True)


if __name__ == "__main__":
    main()
