nodes:
  root_joint: 2
  min_score: 0.0
  max_nodes_per_view: 10
  canvas_size:
  - 64
  - 48
  canvas_sigma: 1.0
hypergraph:
  pixel_threshold: 1024.0
  pairwise_mode: scaled
  pairwise_scale: 4.0
  max_edges: 200000
  dominant_scale: 0.25
  lam: 0.01
  singleton_cue: 0.3
node_features:
  d_model: 96
  n_heads: 4
  n_points: 4
  feature_source: heatmaps
  backbone_channels:
  - 256
  - 256
  - 256
  num_joints: 15
  heatmap_widths:
  - 16
  - 32
  - 64
  heatmap_groups: 8
  half_pixel: true
  use_score: true
  use_pose: true
  pose_gain: 4.0
denoiser:
  node_in_dim: 96
  d_model: 96
  num_layers: 2
  heads: 4
  dropout: 0.1
  noise_gate: true
  noise_gate_floor: 0.0
  global_edge_attention: false
  global_heads: 4
  ffn_ratio: 4
  cue_eps: 1.0e-06
  time_max_period: 10000.0
  head_init_std: 0.001
  output_clip: 30.0
  uniform_mass: 0.1
  cue_conditioning: joint
diffusion:
  num_train_steps: 1000
  schedule_s: 0.008
  alpha_bar_min: 0.0001
  sampling_steps: 10
  eta: 0.0
  start: zeros
  self_correction: true
  clip: 30.0
  log_eps: 1.0e-12
  alpha_bar_floor: 1.0e-08
  gt_logit_scale: 5.0
  gt_target: release
  loss_mode: release
  x_loss_weight: 0.5
  u_loss_weight: 0.25
  min_train_t: 1
sinkhorn:
  num_iters: 4
  num_iters_step: 2
  capacity: 10
  dustbin_prior: 0.6607
  dustbin_eps_mass: 0.001
  marginals: capacity
  fallback_edge: true
decode:
  matcher_threshold: 0.001
  min_real_views: 2
  max_people: 10
