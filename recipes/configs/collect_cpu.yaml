# probe run collect --config collect_cpu
# The CPU-sized ORM dataset from the three shipped pi_nav policies (pi_nav over pi_loc, 50 Hz,
# recorded at 25 Hz): 2 worker processes x 32 scenes, one core each; resumable (the same command
# continues a killed run). Output in data/collect_cpu (kept out of git).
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
  - id: nav1
    controller: "probe.policies.controller:make_hierarchy_controller"
    checkpoint: probe/checkpoints/navigation/nav1.pt
    weight: 1.0
    params: {}
  - id: nav2
    controller: "probe.policies.controller:make_hierarchy_controller"
    checkpoint: probe/checkpoints/navigation/nav2.pt
    weight: 1.0
    params: {}
  - id: nav3
    controller: "probe.policies.controller:make_hierarchy_controller"
    checkpoint: probe/checkpoints/navigation/nav3.pt
    weight: 1.0
    params: {}
n_trajectories: 10000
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
