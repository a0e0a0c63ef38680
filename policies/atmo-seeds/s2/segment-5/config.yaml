env:
  num_envs: 512
  episode_length_s: 5.0
  spawn_half_width: 1.0
  spawn_height:
  - 1.0
  - 2.0
  spawn_roll_pitch: 0.5235987755982988
  spawn_velocity: 0.1
  spawn_tilt:
  - 0.0
  - 0.5235987755982988
  initial_motor_state: hover
  max_speed: 2.0
  max_distance_xy: 1.5
  max_height: 3.0
  max_body_rate: 50.0
  terminate_on_belly_landing: true
  observation_noise: true
  max_delay_steps: 3
  push: true
  disturbance: paper+bias
  bias_scale: 1.0
  push_time_fraction: 0.8
  push_duration_max: 0.2
  push_force_scale: 0.2
  push_moment_scale: 0.2
  tilt_rate_min: -1.0
  randomize: true
  per_rotor_randomization: false
  nthread: 1
reward:
  lin_vel: -0.1
  ang_vel: -0.3
  spin: -0.3
  action_rate: -0.07
  ground_thrust: -0.13
  orientation: -0.1
  died: -2.0
  impulse: -1.0
  distance_xy: 0.3
  distance_linear: -0.5
  descending: 1.5
  descent_speed: 0.5
  descent_slowdown: 0.75
  descent_speed_min: 0.25
  tilt: 0.4
  tilt_width: 1.0
  tilt_height_gate: false
  contact_in_acceptance: 0.4
  gate_contact_on_touchdown_tilt: true
  touchdown_bonus: 16.0
  touchdown_centering: 0.5
  no_touchdown: -2.0
  touchdown_tilt_low: 0.7853981633974483
  touchdown_tilt_high: 1.3439035240356338
  touchdown_speed_good: 0.55
  touchdown_speed_bad: 1.0
ppo:
  horizon: 32
  num_epochs: 5
  num_minibatches: 2
  learning_rate: 0.001
  desired_kl: 0.01
  clip: 0.2
  gamma: 0.99
  lam: 0.95
  value_loss_coef: 1.0
  entropy_coef: 0.002
  max_grad_norm: 1.0
  init_std: 0.5
  actor_hidden:
  - 128
  - 128
  critic_hidden:
  - 128
  - 128
  obs_normalization: true
  init_tilt_bias: 1.0
  overlap_update: true
  overlap_weight_max: 2.0
run:
  max_env_steps: 54001664
  max_wall_time_s: 200000
  eval_interval_s: 60.0
  eval_interval_steps: 1998848
  eval_episodes: 256
  final_eval_episodes: 1000
  checkpoint_interval: 50
  torch_threads: 1
stages:
- at_update: 1344
  reward:
    tilt: 0.8
- at_update: 1954
  reward:
    tilt: 1.2
- at_update: 2926
  reward:
    descent_speed: 0.7
