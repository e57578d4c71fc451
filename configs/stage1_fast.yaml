# Stage I fast preset (ours, = Stage1Config.fast() with the CPU run's hypergraph settings):
# width 32 node features, DenoiserConfig.fast(32, 32) (separable cue conditioning, static cache).
# Diffusion / Sinkhorn / decoding stay the release's (10 DDIM steps).
# Usage: OMP_NUM_THREADS=1 dispose train stage1 --config configs/stage1_fast.yaml --out runs/stage1_fast
model:
  node_features:
    d_model: 32
  denoiser:
    node_in_dim: 32
    d_model: 32
    num_layers: 2
    heads: 4
    global_heads: 4
    ffn_ratio: 2
    global_edge_attention: false
    cue_conditioning: separable
