# probe run train_navigation --config train_navigation_cpu_clearance   # alone on the 2 cores: 90 min
# train_navigation_cpu_solo (nav4: nav3's scales, seed 4, the 1 : 2 : 3 mix, B = 256) with one change:
# the shaping term `clearance` (probe/envs/rewards.py), 5 per metre of free passage gained beside the
# movable box. It is potential-based, so an episode earns at most 5 x 0.7 m = 3.5, and it pays at once
# for turning a long box or pushing it aside, which the goal bonus pays for only seconds later.
output_dir: outputs/train_navigation_cpu_clearance
seed: 4
policy_id: nav5
loc_checkpoint: probe/checkpoints/locomotion/pi_loc.pt
env:
  task: navigation
  num_envs: 256
  nthread: 2  # alone on the machine: both cores for the physics
  difficulty: [easy, medium, medium, hard, hard, hard]
  time_limit: 60.0
  reward_scales: {goal: 10.0, timeout: -1.0, distance: -0.06, time: -0.01, side_limits: -0.1, heading: -0.05, clearance: 5.0}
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
