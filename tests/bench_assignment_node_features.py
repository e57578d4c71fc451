"""Timing of heatmap rendering + the node feature encoder on CPU (not a test).

Usage: python tests/bench_assignment_node_features.py [threads]
Shelf scale: 5 views of 1032 x 776 px, 5 detections each; and 31 views, 6 each.
"""
import sys
import time

import torch

from dispose.assignment.node_features import NodeFeatureConfig, NodeFeatureEncoder, NodeInputs, pixels_to_norm
from dispose.data.heatmaps import render_heatmaps


def main():
    torch.set_num_threads(int(sys.argv[1]) if len(sys.argv) > 1 else 2)
    torch.manual_seed(0)
    W, H = 1032, 776
    for V, N in ((5, 5), (31, 6)):
        pose = torch.rand(V, N, 15, 3) * torch.tensor([W, H, 1.0])
        valid = torch.ones(V, N, dtype=torch.bool)
        root, size = pose[:, :, 2, :2], torch.tensor([[W, H]] * V, dtype=torch.float32)
        inp = NodeInputs(pixels_to_norm(root, size[:, None], False), valid, pose[:, :, 2, 2], root, pose, valid, size)
        enc = NodeFeatureEncoder(NodeFeatureConfig()).eval()
        r, e = [], []
        with torch.inference_mode():
            for i in range(12):
                t0 = time.perf_counter()
                hm = render_heatmaps(pose, valid, (W // 4, H // 4), 4.0, 2.0)
                t1 = time.perf_counter()
                enc(inp, heatmaps=hm)
                t2 = time.perf_counter()
                if i >= 2:
                    r.append(t1 - t0)
                    e.append(t2 - t1)
        r.sort()
        e.sort()
        print(f"V={V} N={N}: render min {1e3 * r[0]:.1f} ms median {1e3 * r[5]:.1f}; "
              f"encode min {1e3 * e[0]:.1f} ms median {1e3 * e[5]:.1f}")


if __name__ == "__main__":
    main()
