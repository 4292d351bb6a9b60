sim:
  scene: scene_v3_arm3.xml
  motor_range_mm: 750.0
  sample_spacing_mm: 1.0
  settle_position_mm: 0.5
  settle_velocity_mm_s: 5.0
  settle_position_deg: 0.5
  settle_velocity_deg_s: 5.0
  move_timeout_s: 5.0
  world: gantry
dataset:
  grid_step_mm: 5.0
  grid_max_mm: 785.0
  test_size: 200
  test_seed: 10
  sample_seed: 0
  test_with_replacement: false
  path: ''
  authors_folder: ''
cae:
  architecture: light
  epochs: 40
  batch_size: 32
  learning_rate: 0.001
  code_size: 32
  weights: ''
  precision: float32
  seed: 0
  train_threads: 1
  device: auto
models:
  learning_rate: 1.0
  rho: 0.95
  epsilon: 1.0e-07
  batch_size: 16
  recent_samples: 16
  forward_hidden:
  - 32
  - 320
  inverse_hidden:
  - 32
  - 320
  - 320
  inverse_activation: linear
  inverse_dropout: 0.1
  compiled_epoch: true
  compiled_adadelta: true
  gradients: hand
memory:
  capacity: 1000
  offer_probability: 0.01
goals:
  grid: 3
  fixed: true
  sigma: 0.5
  learning_rate: 0.5
  learning_rate_divisor: 2000.0
  pretrain_iterations: 100
  authors_two_sample_update: false
  pace_to_authors: true
monitor:
  mse_buffer_size: 10
  mse_update_period: 40
  pe_buffer_initial: 10
  pe_buffer_min: 10
  pe_buffer_max: 50
  min_errors_for_slope: 5
  switch_threshold: 0.001
  min_dwell: 50
  random_goal_probability: 0.01
  fixed_noise: true
  fixed_sigma: 0.05
  sigma_initial: 0.15
  sigma_min: 0.01
  sigma_max: 0.15
  slope_at_sigma_min: -0.001
  slope_at_sigma_max: 0.0001
  valence_scale: 0.001
  threshold_units: slope_noise
  t_at_sigma_min: -2.0
  t_at_sigma_max: 0.2
  switch_t: 2.0
  valence_t_scale: 2.0
  fraction_at_sigma_min: -0.00068
  fraction_at_sigma_max: 6.8e-05
  switch_fraction: 0.0006
  valence_fraction_scale: 0.0006
  authors_switch_bug: false
  authors_skip_updates_on_random: false
  authors_crash_on_first_random: false
selection:
  goal_rule: paper
  command_rule: random_motor
  progress_window: 15
  progress_temperature: 6.0
  progress_epsilon: 0.1
run:
  iterations: 5000
  seed: 9
  greedy_probability: 0.03
  checkpoint_every: 250
  video_frames: 200
  reference_updates: 1500
  tensorboard: false
evaluation:
  competence: true
  every: 100
  every_samples: 40000
  goals: 300
  cell_mm: 25.0
  candidates: 200000
  seed: 36
