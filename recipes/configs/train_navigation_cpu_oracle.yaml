# probe run train_navigation --config train_navigation_cpu_oracle   # one stage: 90 min, as nav1
# The sighted reference, never shipped nor collected with: nav1's seed, reward and schedule with an
# actor that also reads the boxes' ground truth (present, static, pose, size, touched) beside its
# 30 s history (policy.privileged_actor). eval_navigation's `oracle` row evaluates it on the blind
# policies' scenes: the Hard target is each blind policy >= 0.85 x its Hard success.
output_dir: outputs/train_navigation_cpu_oracle
seed: 1
policy_id: oracle
loc_checkpoint: probe/checkpoints/locomotion/pi_loc.pt
policy:
  privileged_actor: true
env:
  task: navigation
  num_envs: 64
  nthread: 1  # as nav1 (two runs side by side, one core each): the same budget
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
