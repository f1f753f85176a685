# probe run train_navigation --config train_navigation_cpu_solo   # one run alone on the 2 cores: 90 min, ~12.5 M frames
# One π_nav run with the whole machine (session 14's test of scale, not shipped): nav3's reward
# scales, seed 4, Hard-weighted from the start (nav1's 1 : 2 : 3 mix), and B = 256 scenes with the
# physics on both cores, where the hierarchy steps ~1.4x faster per scene than at B = 64
# (docs/results.md). It had 3x nav3's frames and did not solve more Hard scenes (docs/results.md).
output_dir: outputs/train_navigation_cpu_solo
seed: 4
policy_id: nav4
loc_checkpoint: probe/checkpoints/locomotion/pi_loc.pt
env:
  task: navigation
  num_envs: 256
  nthread: 2  # alone on the machine: both cores for the physics
  difficulty: [easy, medium, medium, hard, hard, hard]
  time_limit: 60.0
  reward_scales: {goal: 10.0, timeout: -1.0, distance: -0.06, time: -0.01, side_limits: -0.1, heading: -0.05}
ppo:
  steps_per_env: 32
  total_frames: 40000000  # not reached: the wall-time budget ends the run
  max_wall_minutes: 90.0  # the issue's budget per policy
  entropy_coeff: 0.01
  gamma: 0.995  # 25 Hz: a horizon of ~8 s, so the goal bonus reaches back across the corridor
  update_threads: 2
checkpoint_every: 25
torch_threads: 1
resume: false
