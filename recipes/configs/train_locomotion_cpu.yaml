# probe run train_locomotion --config train_locomotion_cpu
output_dir: outputs/train_locomotion_cpu
seed: 0
env:
  task: locomotion
  num_envs: 128
  difficulty: null
  time_limit: 20.0
ppo:
  steps_per_env: 24
  total_frames: 12000000
  max_wall_minutes: 85.0
checkpoint_every: 25
resume: false
