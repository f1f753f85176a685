# probe run train_navigation --config train_navigation_large_1
# The authors' scale (2048 envs, 1000 iterations) on a many-core host; MuJoCo physics on 16 threads.
output_dir: outputs/train_navigation_large_1
seed: 1
policy_id: nav1
loc_checkpoint: probe/checkpoints/locomotion/pi_loc.pt
env:
  task: navigation
  num_envs: 2048
  nthread: 16
  difficulty: [easy, medium, hard]
  time_limit: 60.0
ppo:
  steps_per_env: 24
  total_frames: 49152000
  max_wall_minutes: 1200.0
  entropy_coeff: 0.01
  gamma: 0.995
  update_threads: 16
checkpoint_every: 25
torch_threads: 4
# π_nav's networks, PPO's loss, the optimiser and the training batches on the GPU; the scenes and
# the frozen π_loc step on the CPU. Refused at launch where torch finds no CUDA device (device=cpu runs it there).
device: cuda
resume: false
