# probe run collect --config collect_cpu
# The CPU-sized ORM dataset from the three shipped pi_nav policies (pi_nav over pi_loc, 50 Hz,
# recorded at 25 Hz): 2 worker processes x 128 scenes, one core each; resumable (the same command
# continues a killed run). Output in data/collect_cpu (kept out of git). 128 scenes a worker: the
# per-step Python of the controllers is paid once for all of them (benchmarks/dataset.py, steady
# state: 6.7k trajectories/h at 32, 13.6k at 64, 18.5k at 128).
output_dir: data/collect_cpu
seed: 0
env:
  task: navigation
  num_envs: 128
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
n_trajectories: 30000  # ~1.7 h on 2 cores at 18.5k/h; train_orm_cpu trains on its curated set
record_every: 2
shard_size: 16
workers: 2
backend: processes
ray_address: null
curation:
  enabled: true
  # Target shares of the contact modes (normalised). Equal shares would let the rarest mode set the
  # size of the whole curated set (count / share). The policies almost never touch both static
  # boxes of a Hard scene (multi_static: 7 of these 30 K episodes): a 0.1 % target for them capped
  # the curated set at 7007, so they are pruned (0). No-contact episodes, the paper's most
  # over-represented mode, are cut to 10 %.
  targets: {none: 0.1, direct_movable: 0.2, direct_static: 0.15, multi_static: 0.0,
            movable_indirect_static: 0.275, movable_direct_static: 0.275, other: 0.0}
progress: true
