# probe run rollout --config rollout_cpu
output_dir: outputs/rollout
seed: 0
steps: 500
controller: trot
command: [0.3, 0.0, 0.0]
env:
  task: navigation
  num_envs: 2
  difficulty: [hard]
