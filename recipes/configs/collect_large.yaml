# probe run collect --config collect_large
# The paper-scale dataset (180K trajectories before curation, 3 navigation policies) as Ray
# tasks: set ray_address=auto (or host:port) to join a running cluster, whose nodes must all see
# output_dir (a shared filesystem); with ray_address null a local cluster of `workers` CPUs starts.
# The three policies are scripted stand-ins with different lateral biases; replace them by the
# trained pi_nav checkpoints, e.g. {id: nav_a, controller: "package.module:factory", checkpoint: path}.
output_dir: data/collect_large
seed: 0
env:
  task: navigation
  num_envs: 32
  nthread: 1
  difficulty: [easy, medium, hard]
  time_limit: 60.0
difficulty_weights: {easy: 1.0, medium: 1.0, hard: 1.0}
policies:
  - id: scripted_wide
    controller: scripted
    checkpoint: null
    weight: 1.0
    params: {lateral: 0.7}
  - id: scripted_center
    controller: scripted
    checkpoint: null
    weight: 1.0
    params: {lateral: 0.2}
  - id: scripted_fast
    controller: scripted
    checkpoint: null
    weight: 1.0
    params: {speed: [0.35, 0.4], stall_window_s: 3.0}
n_trajectories: 180000
record_every: 2
shard_size: 512
workers: 16
backend: ray
ray_address: null
curation:
  enabled: true
  targets: {none: 1.0, direct_movable: 1.0, direct_static: 1.0, multi_static: 1.0,
            movable_indirect_static: 1.0, movable_direct_static: 1.0, other: 0.0}
progress: true
max_blowup_fraction: 0.5
