# probe run collect --config collect_large
# The paper-scale dataset (180K trajectories before curation, the 3 shipped pi_nav policies) as Ray
# tasks: set ray_address=auto (or host:port) to join a running cluster, whose nodes must all see
# output_dir and the driver's working directory at the same paths (a shared filesystem; relative
# paths resolve in that directory); with ray_address null a local cluster of `workers` CPUs starts.
output_dir: data/collect_large
seed: 0
env:
  task: navigation
  num_envs: 128  # scenes a worker: the controllers' per-step Python is paid once a batch (see collect_cpu)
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
n_trajectories: 180000
record_every: 2
shard_size: 512
workers: 16
backend: ray
ray_address: null
curation:
  enabled: true
  # Target shares of the contact modes (normalised). Equal shares would let the rarest mode set the
  # size of the whole curated set: the policies almost never touch both static boxes of a Hard
  # scene (multi_static, ~0.1 % of episodes), so it keeps about its natural share; no-contact
  # episodes, the paper's most over-represented mode, are cut to 10 %.
  targets: {none: 0.1, direct_movable: 0.2, direct_static: 0.15, multi_static: 0.001,
            movable_indirect_static: 0.275, movable_direct_static: 0.275, other: 0.0}
progress: true
max_blowup_fraction: 0.5
