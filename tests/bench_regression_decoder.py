"""Forward timing of the Stage II keypoint-mode encoder + decoder at Shelf scale (not a test).

Usage: python tests/bench_regression_decoder.py [threads] [repeats]
Shelf scale: 5 views of 1032 x 776 px, 4 people, ``DecoderConfig.small()`` /
``KeypointEncoderConfig.small()``. Prints median milliseconds of encoder and decoder
forward (eval, no grad) and of one training step's forward + backward.
"""
import statistics
import sys
import time

import torch

from dispose.regression import (DecoderConfig, HypergraphPoseDecoder, KeypointEncoderConfig, KeypointHeatmapEncoder,
                                Stage2Targets, stack_slots, stage2_losses)
from dispose.regression.prior import place_prior
from ring_rigs import ring_cams


def main(threads: int = 2, repeats: int = 10) -> None:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    V, P = 5, 4
    cams = ring_cams(V, 1000.0, (1032, 776))
    roots = torch.cat([(torch.rand(P, 2) - 0.5) * 1600, torch.full((P, 1), 900.0)], -1)
    gt = place_prior(roots.double()) + torch.randn(P, 15, 3, dtype=torch.float64) * 40
    uv, _ = cams.project(gt)
    kp = torch.cat([uv, torch.full((V, P, 15, 1), 0.9, dtype=torch.float64)], -1).float()
    enc = KeypointHeatmapEncoder(KeypointEncoderConfig.small())
    dec = HypergraphPoseDecoder(DecoderConfig.small())
    targets = Stage2Targets(pseudo_2d=kp[None], image_size=cams.image_size, person_valid=torch.ones(P, dtype=bool))
    t_enc, t_dec, t_train = [], [], []
    enc.eval(), dec.eval()
    with torch.no_grad():
        for i in range(repeats + 2):
            t0 = time.perf_counter()
            maps = enc.encode_keypoints(kp, cams.image_size)
            t1 = time.perf_counter()
            dec(cams, maps, roots)
            t2 = time.perf_counter()
            if i >= 2:
                t_enc.append(t1 - t0)
                t_dec.append(t2 - t1)
    enc.train(), dec.train()
    for i in range(repeats + 2):
        t0 = time.perf_counter()
        loss = stage2_losses(stack_slots([dec(cams, enc.encode_keypoints(kp, cams.image_size), roots)]), targets)
        loss.total.backward()
        if i >= 2:
            t_train.append(time.perf_counter() - t0)
    ms = lambda xs: 1000 * statistics.median(xs)  # noqa: E731
    print(f"threads={threads} V={V} P={P}: encoder {ms(t_enc):.1f} ms, decoder {ms(t_dec):.1f} ms (eval forward); "
          f"train step fwd+bwd {ms(t_train):.1f} ms")


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:3]))
