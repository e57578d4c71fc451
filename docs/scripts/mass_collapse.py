"""Share of hyperedges above a mass threshold after each projected DDIM step (Shelf test frames 300..363,
shipped Stage I, one batch): how much a sampler that drops collapsed edges mid-run could save."""
import torch

from dispose.assignment.diffusion import ddim_sample
from dispose.assignment.model import collate, prepare_frames
from dispose.data.shelf import load_shelf_campus
from dispose.data.paths import default_data_root
from dispose.pipeline.learned import load_stage1

torch.set_num_threads(1)
model = load_stage1(None).eval()
frames = load_shelf_campus(default_data_root() / "shelf", "shelf", split="test")[:64]
batch = collate([p.graph for p in prepare_frames(frames, model.cfg)], model.cfg)
with torch.inference_mode():
    cache = model.denoiser.precompute(model.encode_nodes(batch), batch.layout, batch.cue)

    def denoise(x, t):
        tt = torch.full((batch.num_frames,), int(t), dtype=torch.long)
        return model.denoiser(None, None, x, None, tt, alpha_bar_t=model.alpha_bar[tt], cache=cache).float()

    res = ddim_sample(denoise, batch.support, model.cfg.diffusion, sinkhorn_cfg=model.cfg.sinkhorn,
                      return_trajectory=True)
print(f"{batch.support.num_edges} hyperedges in {batch.num_frames} frames; share of edges with mass above")
print("state | > 1e-2 | > 1e-3 | > 1e-4")
for k, x in enumerate(res.trajectory):
    print(k, *(f"{float((x > thr).double().mean()):.3f}" for thr in (1e-2, 1e-3, 1e-4)), sep=" | ")
