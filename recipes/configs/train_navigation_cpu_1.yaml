# probe run train_navigation --config train_navigation_cpu_1   # one stage: 90 min, ~6.2 M frames
# π_nav policy 1 of 3 (paper §IV-B: different seeds and reward combinations): the authors' reward scales.
output_dir: outputs/train_navigation_cpu_1
seed: 1
policy_id: nav1
loc_checkpoint: probe/checkpoints/locomotion/pi_loc.pt
env:
  task: navigation
  num_envs: 64
  nthread: 1  # two policies train side by side, one core each
  # Medium twice and Hard three times as often as Easy: the failures are stuck at static boxes,
  # which only Medium and Hard scenes have (docs/results.md); Easy stays in the mix.
  difficulty: [easy, medium, medium, hard, hard, hard]
  time_limit: 60.0

ppo:
  steps_per_env: 32
  total_frames: 20000000  # not reached: the wall-time budget ends the run
  max_wall_minutes: 90.0  # the issue's budget per policy
  entropy_coeff: 0.01
  gamma: 0.995  # 25 Hz: a horizon of ~8 s, so the goal bonus reaches back across the corridor
  update_threads: 1
checkpoint_every: 25
resume: false
