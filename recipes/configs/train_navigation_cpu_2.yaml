# probe run train_navigation --config train_navigation_cpu_2   # one run: 90 min, as nav1
# π_nav policy 2 of 3 (paper §IV-B: different seeds and reward combinations): lighter distance and
# side-limit penalties than nav3, no heading term.
# The mix of the shipped nav2's two runs, in one: every difficulty alike, then Hard twice as often.
# Neither this nor nav1's mix (Medium x2, Hard x3) from the start has yet matched the shipped nav2
# at every difficulty in one run (docs/results.md, π_nav); the shipped nav2 is its two stages at
# commit 90f1eab.
output_dir: outputs/train_navigation_cpu_2
seed: 2
policy_id: nav2
loc_checkpoint: probe/checkpoints/locomotion/pi_loc.pt
env:
  task: navigation
  num_envs: 64
  nthread: 1  # two policies train side by side, one core each
  difficulty: [easy, medium, hard]
  time_limit: 60.0
  reward_scales: {goal: 10.0, timeout: -1.0, distance: -0.03, time: -0.01, side_limits: -0.05, heading: 0.0}
difficulty_schedule:
  - {from_frames: 2400000, difficulty: [easy, medium, hard, hard]}
ppo:
  steps_per_env: 32
  total_frames: 20000000  # not reached: the wall-time budget ends the run
  max_wall_minutes: 90.0  # the issue's budget per policy
  entropy_coeff: 0.01
  gamma: 0.995  # 25 Hz: a horizon of ~8 s, so the goal bonus reaches back across the corridor
  update_threads: 1
checkpoint_every: 25
resume: false
