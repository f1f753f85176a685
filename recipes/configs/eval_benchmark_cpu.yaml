# probe run eval_benchmark --config eval_benchmark_cpu
# Table I: 1000 fresh scenes per difficulty (scene keys [0x50524245, seed, difficulty, i], disjoint
# from every training and dataset scene), the three π_nav policies round robin over π_loc, the
# deployed ORM over each finished episode, and the non-learned baseline's rows beside it.
output_dir: outputs/eval_benchmark_cpu
seed: 3000
controller: policy
loc_checkpoint: probe/checkpoints/locomotion/pi_loc.pt
nav_checkpoints:
  - probe/checkpoints/navigation/nav1.pt
  - probe/checkpoints/navigation/nav2.pt
  - probe/checkpoints/navigation/nav3.pt
orm_checkpoint: probe/checkpoints/orm/orm.pt
baseline: true
difficulties: [easy, medium, hard]
n: 1000
num_envs: 64
nthread: 2
# Two worker processes per difficulty (scenes 0, 2, 4, ... and 1, 3, 5, ...), 32 envs and one
# physics thread each: the cores stay busy with physics and networks alike.
workers: 2
time_limit: 60.0
domain_randomization: true
# false: each ORM run once over each finished episode (Reconstructor.episode, in a worker thread while
# the batch steps on). true: streamed step by step as on a robot (Reconstructor.stream), about three
# times slower. Both give the same answers to float32 rounding: the ORM only observes.
orm_online: false
# The ORM runs with its checkpoint's deploy settings (mirror averaging, a 0.5 s filter, fp32 for the
# shipped orm.pt; probe/checkpoints/orm/manifest.json); override any by name, e.g.
# orm_deploy.mirror_average=false.
orm_deploy: {}
keep_episodes: 2
figures: true
animations: 1
animation_stride: 5
torch_threads: 1
