# Stage I static-trunk preset with width-64 step layers (ours, = Stage1Config.split(step_width=64)):
# as configs/stage1_split.yaml, but the two per-step layers are 64 wide. Over three seeds it associates
# nearly as well as the shipped architecture and runs ~1.7x faster (docs/stage1.md, "Static-trunk preset").
# Usage: OMP_NUM_THREADS=1 dispose train stage1 --config configs/stage1_split64.yaml --out runs/stage1_split64
model:
  denoiser:
    num_layers: 4
    static_layers: 2
    step_d_model: 64
