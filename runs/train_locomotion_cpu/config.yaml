# probe run train_locomotion --config outputs/train_locomotion_cpu/config.yaml
# resolved config, written by: probe run train_locomotion --config train_locomotion_cpu
output_dir: outputs/train_locomotion_cpu
seed: 0
env:
  task: locomotion
  num_envs: 128
  nthread: 2
  difficulty: null
  kp: 35.0
  kd: 0.5
  action_scale: 0.25
  gait_frequency: 3.0
  domain_randomization: true
  time_limit: 20.0
  goal_x: 3.4
policy:
  actor_hidden:
  - 512
  - 256
  - 128
  critic_hidden:
  - 512
  - 256
  - 128
  adaptation_hidden:
  - 256
  - 128
  history: 30
  init_log_std: -0.5
  action_scale: 0.25
  stride_x: 0.6
  stride_y: 0.5
  stride_yaw: 0.35
  lift: 0.6
ppo:
  steps_per_env: 24
  total_frames: 12000000
  max_wall_minutes: 85.0
  epochs: 5
  minibatches: 4
  lr: 0.001
  desired_kl: 0.01
  clip_epsilon: 0.2
  gamma: 0.99
  lmbda: 0.95
  entropy_coeff: 0.005
  critic_coeff: 1.0
  max_grad_norm: 1.0
  update_threads: 2
adaptation_coeff: 1.0
checkpoint_every: 25
resume: false
torch_threads: 1
