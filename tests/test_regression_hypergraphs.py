"""Incidence builders of the Stage II hypergraphs vs loop references."""
import torch

from dispose.regression.hypergraphs import (KIND_JOINT, KIND_PART, KIND_PERSON, PANOPTIC15_PART_GROUPS,
                                            multiview_incidence, person_part_incidence)


def _pairs(index):
    return sorted(map(tuple, index.t().tolist()))


def _multiview_loop(valid):
    V, N, J = valid.shape
    pairs = []
    for v in range(V):
        for n in range(N):
            for j in range(J):
                if valid[v, n, j]:
                    node = (v * N + n) * J + j
                    pairs.append((node, v * N + n))
                    pairs.append((node, V * N + n * J + j))
    return sorted(pairs)


def _person_part_loop(valid, parts):
    N, J = valid.shape
    pairs = []
    for n in range(N):
        for j in range(J):
            if valid[n, j]:
                pairs.append((n * J + j, n))
        for g, members in enumerate(parts):
            for j in members:
                if valid[n, j]:
                    pairs.append((n * J + j, N + n * len(parts) + g))
    return sorted(pairs)


def test_multiview_incidence_matches_loop():
    g = torch.Generator().manual_seed(1)
    for V, N, J in [(1, 1, 1), (2, 3, 15), (5, 4, 15), (3, 0, 15)]:
        valid = torch.rand(V, N, J, generator=g) > 0.3
        inc = multiview_incidence(valid)
        assert _pairs(inc.index) == _multiview_loop(valid)
        assert inc.num_nodes == V * N * J and inc.num_edges == V * N + N * J
        assert inc.kind.tolist() == [KIND_PERSON] * (V * N) + [KIND_JOINT] * (N * J)
        assert inc.slot.tolist() == [n for _ in range(V) for n in range(N)] + [j for _ in range(N) for j in range(J)]


def test_person_part_incidence_matches_loop():
    g = torch.Generator().manual_seed(2)
    for N in (1, 3, 10):
        valid = torch.rand(N, 15, generator=g) > 0.2
        inc = person_part_incidence(valid)
        assert _pairs(inc.index) == _person_part_loop(valid, PANOPTIC15_PART_GROUPS)
        G = len(PANOPTIC15_PART_GROUPS)
        assert inc.num_edges == N + N * G and inc.num_nodes == N * 15
        assert inc.kind.tolist() == [KIND_PERSON] * N + [KIND_PART] * (N * G)
        assert inc.slot[N:].tolist() == list(range(G)) * N


def test_every_panoptic_joint_is_in_exactly_one_part():
    members = sorted(j for part in PANOPTIC15_PART_GROUPS for j in part)
    assert members == list(range(15))


def test_instance_slots_of_concatenated_frames():
    valid = torch.ones(2, 4, 15, dtype=torch.bool)  # 2 views; 2 frames x 2 people concatenated along N
    inst = torch.tensor([0, 1, 0, 1])
    g1 = multiview_incidence(valid, inst)
    ref = multiview_incidence(valid)
    assert torch.equal(g1.index, ref.index) and torch.equal(g1.kind, ref.kind)
    person = g1.kind == KIND_PERSON
    assert g1.slot[person].tolist() == [0, 1, 0, 1] * 2
    g2 = person_part_incidence(valid[0], instance=inst)
    assert g2.slot[g2.kind == KIND_PERSON].tolist() == [0, 1, 0, 1]
    # every hyperedge joins nodes of one person: frames (persons 0-1 vs 2-3) never share one
    for g, per_person in ((g1, 15), (g2, 15)):
        node_person = (g.index[0] // per_person) % 4
        for e in g.index[1].unique():
            assert node_person[g.index[1] == e].unique().numel() == 1
