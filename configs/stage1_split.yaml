# Stage I static-trunk preset (ours, = Stage1Config.split()): the shipped run's node features,
# hypergraph pruning (with the metric test added after it, docs/stage1.md), data, labels and loop; the denoiser's two width-96 layers run once per
# frame (trunk, no x_t / t) and two width-32 layers run per DDIM step (docs/stage1_speed.md).
# Usage: OMP_NUM_THREADS=1 dispose train stage1 --config configs/stage1_split.yaml --out runs/stage1_split
model:
  denoiser:
    num_layers: 4
    static_layers: 2
    step_d_model: 32
