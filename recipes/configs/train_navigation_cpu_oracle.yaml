# probe run train_navigation --config train_navigation_cpu_oracle   # alone on the 2 cores: 90 min
# A diagnostic, never shipped: train_navigation_cpu_solo (nav4) with an actor that reads the boxes'
# ground truth (present, static, pose, size, touched) beside its 30 s history. What it solves in Hard
# within the same budget tells how much of the blind policies' shortfall is not knowing the scene
# (room for a teacher-student distillation) and how much is the task itself.
output_dir: outputs/train_navigation_cpu_oracle
seed: 4
policy_id: oracle
loc_checkpoint: probe/checkpoints/locomotion/pi_loc.pt
policy:
  privileged_actor: true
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
