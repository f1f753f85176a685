# probe run train_navigation --config train_navigation_cpu_1         # stage 1: 2.4 M frames, all difficulties alike
# probe run train_navigation --config train_navigation_cpu_1_stage2  # stage 2: resumes it, Hard twice as often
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
  total_frames: 2400000  # stage 1; stage 2 (train_navigation_cpu_1_stage2) resumes to 90 min
  max_wall_minutes: 85.0
  entropy_coeff: 0.01
  gamma: 0.995  # 25 Hz: a horizon of ~8 s, so the goal bonus reaches back across the corridor
  update_threads: 1
checkpoint_every: 25
resume: false
