# probe run train_navigation --config train_navigation_cpu_1
# π_nav policy 1 of 3 (paper §IV-B: different seeds and reward combinations).
output_dir: outputs/train_navigation_cpu_1
seed: 1
policy_id: nav1
loc_checkpoint: probe/checkpoints/locomotion/pi_loc.pt
env:
  task: navigation
  num_envs: 64
  nthread: 1  # the three policies can train side by side, one core each
  difficulty: [easy, medium, hard]
  time_limit: 60.0

ppo:
  steps_per_env: 32
  total_frames: 8000000
  max_wall_minutes: 85.0
  entropy_coeff: 0.01
  gamma: 0.995  # 25 Hz: a horizon of ~8 s, so the goal bonus reaches back across the corridor
  update_threads: 1
checkpoint_every: 25
resume: false
