encoder:
  num_joints: 15
  out_channels: 32
  hidden_channels: 16
  num_levels: 2
  canvas_stride: 16
  sigma: 1.5
decoder:
  d_model: 32
  n_heads: 4
  n_points: 4
  n_levels: 2
  d_ffn: 64
  dropout: 0.1
  num_layers: 2
  max_instances: 10
  num_joints: 15
  hg_modes:
  - - node
    - node
  - - edge
    - edge
  hg_heads: 4
  offset_scale: 0.15
  head_init_std: 0.001
  confidence_bias: 2.0
  aggregation_log_weight: 0.5
  min_views: 2
  residual_clamp:
  - 1.0e-06
  - 1.0
  geo_dim: 16
  count_dim: 8
  detach_between_layers: true
  half_pixel: false
  space_center:
  - 0.0
  - 0.0
  - 800.0
  space_size:
  - 8000.0
  - 8000.0
  - 2000.0
  anchor_mode: detections
  anchor:
    min_score: 0.3
    low_score_logit: -6.0
    missing_logit: -8.0
    correction_scale: 0.1
    delta_clip: 4.0
    min_box_frac: 0.02
