# probe run train_navigation --config outputs/nav_c1/config.yaml
# resolved config, written by: probe run train_navigation --config train_navigation_cpu_1 output_dir=outputs/nav_c1 ppo.max_wall_minutes=90 ppo.total_frames=20000000 'env.difficulty=[easy,medium,medium,hard,hard,hard]'
output_dir: outputs/nav_c1
seed: 1
policy_id: nav1
loc_checkpoint: probe/checkpoints/locomotion/pi_loc.pt
env:
  task: navigation
  num_envs: 64
  nthread: 1
  difficulty:
  - easy
  - medium
  - medium
  - hard
  - hard
  - hard
  kp: 35.0
  kd: 0.5
  action_scale: 0.25
  gait_frequency: 3.0
  domain_randomization: true
  time_limit: 60.0
  goal_x: 3.4
  reward_scales: null
policy:
  history_steps: 750
  stride: 10
  actor_hidden:
  - 256
  - 128
  critic_hidden:
  - 256
  - 128
  init_log_std: -0.5
ppo:
  steps_per_env: 32
  total_frames: 20000000
  max_wall_minutes: 90.0
  epochs: 5
  minibatches: 4
  lr: 0.001
  desired_kl: 0.01
  clip_epsilon: 0.2
  gamma: 0.995
  lmbda: 0.95
  entropy_coeff: 0.01
  critic_coeff: 1.0
  max_grad_norm: 1.0
  update_threads: 1
checkpoint_every: 25
resume: false
torch_threads: 1
