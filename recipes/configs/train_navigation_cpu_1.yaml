# probe run train_navigation --config train_navigation_cpu_1
# π_nav policy 1 of 3 (paper §IV-B: different seeds and reward combinations).
output_dir: outputs/train_navigation_cpu_1
seed: 1
policy_id: nav1
loc_checkpoint: probe/checkpoints/locomotion/pi_loc.pt
env:
  task: navigation
  num_envs: 64
  difficulty: [easy, medium, hard]
  time_limit: 60.0

ppo:
  steps_per_env: 32
  total_frames: 8000000
  max_wall_minutes: 85.0
  entropy_coeff: 0.01
checkpoint_every: 25
resume: false
