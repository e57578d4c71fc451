"""Decoder building blocks: masked softmax, hypergraph block, geometric feedback, embeddings."""
import torch

from dispose.regression.blocks import (
    GeometricFeedback,
    HypergraphBlock,
    masked_softmax,
    sinusoidal_embedding,
)
from dispose.regression.hypergraphs import person_part_incidence


def test_masked_softmax_restricts_and_handles_empty_columns():
    logits = torch.tensor([[1.0, 5.0], [2.0, 0.0], [3.0, -1.0]], requires_grad=True)
    mask = torch.tensor([[True, False], [True, False], [False, False]])
    w = masked_softmax(logits, mask, dim=0)
    ref = torch.softmax(torch.tensor([1.0, 2.0]), 0)
    assert torch.allclose(w[:2, 0], ref) and w[2, 0] == 0
    assert torch.equal(w[:, 1], torch.zeros(3))
    w.sum().backward()
    assert torch.isfinite(logits.grad).all()


def test_sinusoidal_embedding_distinguishes_counts():
    e = sinusoidal_embedding(torch.arange(7), 16)
    assert e.shape == (7, 16)
    assert torch.cdist(e, e).add(torch.eye(7) * 10).min() > 0.1


def test_rezero_blocks_are_identity_at_init():
    x = torch.randn(2 * 15, 32)
    g = person_part_incidence(torch.ones(2, 15, dtype=torch.bool))
    block = HypergraphBlock(32, "edge", 4, 0.0)
    assert torch.equal(block(x, g, torch.randn(g.num_edges, 32)), x)
    fb = GeometricFeedback(32, 16, 8, 0.0)
    out = fb(torch.randn(2, 15, 32), torch.rand(2, 15, 3), torch.zeros(2, 15), torch.full((2, 15), 3))
    assert out.shape == (2, 15, 32)


def test_pyg_generated_module_file_is_removed_and_conv_still_works():
    import os
    import sys

    from dispose.regression.blocks import HypergraphBlock, remove_generated_propagate_files
    block = HypergraphBlock(8, "node", 2, 0.0)
    files = [m.__file__ for n, m in sys.modules.items() if n.startswith("torch_geometric.") and "_propagate" in n]
    remove_generated_propagate_files()
    assert files and not any(os.path.exists(f) for f in files)
    index = torch.tensor([[0, 1, 2, 1], [0, 0, 1, 1]])
    from dispose.regression.hypergraphs import Incidence
    graph = Incidence(index=index, kind=torch.zeros(2, dtype=torch.long), slot=torch.zeros(2, dtype=torch.long),
                      num_nodes=3, num_edges=2)
    out = block(torch.randn(3, 8), graph, torch.randn(2, 8))
    assert out.shape == (3, 8) and torch.isfinite(out).all()
