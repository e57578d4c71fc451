

def test_popcount_without_numpy_2(monkeypatch):
    """numpy 1.x has no np.bitwise_count: the byte-table fallback counts the same bits (non-contiguous input too)."""
    import numpy as np

    from dispose.assignment import hypergraph_growth
    rng = np.random.default_rng(0)
    masks = rng.integers(0, 2 ** 62, size=(50, 3), dtype=np.int64)
    masks[0, 1], masks[1, 1] = 0, 2 ** 63 - 1
    want = np.array([bin(int(m)).count("1") for m in masks[:, 1]])
    np.testing.assert_array_equal(hypergraph_growth.popcount(masks[:, 1]), want)
    monkeypatch.delattr(np, "bitwise_count", raising=False)
    got = hypergraph_growth.popcount(masks[:, 1])
    assert got.dtype == np.int64
    np.testing.assert_array_equal(got, want)
