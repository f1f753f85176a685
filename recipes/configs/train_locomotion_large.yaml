# probe run train_locomotion --config train_locomotion_large
# Many environments on a many-core host (the physics is MuJoCo on CPU threads): 1024 scenes,
# 16 physics threads, the rsl_rl-sized batch of 24 steps per env.
output_dir: outputs/train_locomotion_large
seed: 0
env:
  task: locomotion
  num_envs: 1024
  nthread: 16
  difficulty: null
  time_limit: 20.0
ppo:
  steps_per_env: 24
  total_frames: 200000000
  max_wall_minutes: 600.0
  update_threads: 16
checkpoint_every: 50
torch_threads: 4
# The networks, PPO's loss, the optimiser and the training batches on the GPU; the scenes step on
# the CPU's 16 physics threads. Refused at launch where torch finds no CUDA device (device=cpu runs it there).
device: cuda
resume: false
