# probe run collect --config collect_cpu
# A small dataset on a 2-core machine (~1-2 min): 2 worker processes x 8 scenes, the scripted
# stand-in controller (probe.data.scripted) until trained pi_nav checkpoints exist.
output_dir: data/collect_cpu
seed: 0
env:
  task: navigation
  num_envs: 8
  nthread: 1
  difficulty: [easy, medium, hard]
  time_limit: 60.0
difficulty_weights: {easy: 1.0, medium: 1.0, hard: 1.0}
policies:
  - id: scripted
    controller: scripted
    checkpoint: null
    weight: 1.0
    params: {}
n_trajectories: 64
record_every: 2
shard_size: 16
workers: 2
backend: processes
ray_address: null
curation:
  enabled: true
  targets: {none: 1.0, direct_movable: 1.0, direct_static: 1.0, multi_static: 1.0,
            movable_indirect_static: 1.0, movable_direct_static: 1.0, other: 0.0}
progress: true
