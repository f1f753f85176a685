# probe run collect --config collect_cpu
# The CPU-sized ORM dataset: 2 worker processes x 32 scenes; ~7k trajectories/h on 2 cores
# (measured: 128 in 63 s while other training ran niced), so 16k take ~2.3 h; resumable.
# Policies: the scripted stand-in (probe.data.scripted) until the trained pi_nav checkpoints ship;
# then one entry per policy:  {id: nav1, controller: "probe.policies.controller:make_hierarchy_controller",
#                              checkpoint: probe/checkpoints/navigation/nav1.pt, weight: 1.0, params: {}}
output_dir: data/collect_cpu
seed: 0
env:
  task: navigation
  num_envs: 32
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
n_trajectories: 16000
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
