# probe run train_navigation --config train_navigation_cpu_2_stage2  # stage 2: resumes stage 1, Hard twice as often
# after stage 1: probe run train_navigation --config train_navigation_cpu_2  (2.4 M frames, all difficulties alike)
# π_nav policy 2 of 3 (paper §IV-B: different seeds and reward combinations).
output_dir: outputs/train_navigation_cpu_2
seed: 2
policy_id: nav2
loc_checkpoint: probe/checkpoints/locomotion/pi_loc.pt
env:
  task: navigation
  num_envs: 64
  nthread: 1  # the three policies can train side by side, one core each
  # Hard scenes twice as often: stage 1 plateaus with the failures stuck at static boxes in Hard
  # and Medium scenes (docs/results.md); Easy stays in the mix so that it is not forgotten.
  difficulty: [easy, medium, hard, hard]
  time_limit: 60.0
  reward_scales: {goal: 10.0, timeout: -1.0, distance: -0.03, time: -0.01, side_limits: -0.05, heading: 0.0}
ppo:
  steps_per_env: 32
  total_frames: 8000000
  max_wall_minutes: 90.0  # both stages together: the issue's budget per policy
  entropy_coeff: 0.01
  gamma: 0.995  # 25 Hz: a horizon of ~8 s, so the goal bonus reaches back across the corridor
  update_threads: 1
checkpoint_every: 25
resume: true  # continues stage 1's run in output_dir
