# probe run eval_benchmark --config eval_benchmark_cpu
# Table I: 1000 fresh scenes per difficulty (scene keys [0x50524245, seed, difficulty, i], disjoint
# from every training and dataset scene), the three π_nav policies round robin over π_loc, the ORM
# streamed online at 25 Hz, and the non-learned baseline's rows beside it.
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
time_limit: 60.0
domain_randomization: true
# auto: of exact fp32 and int8 weights with a bfloat16 cache (StreamingORM's fast mode), the one whose
# step is faster on this CPU at this batch, timed when the stream is built (int8 only where bfloat16 is
# native, and only if 10 % faster). int8 was 11 % faster on session 7's host, where Table I's rows moved by
# at most 0.001 IoU against fp32 (paired runs, n=60 per difficulty, same scenes; per-obstacle |ΔIoU| mean
# 0.002, max 0.013); it was 2.5x slower on an AVX2-only CPU (B = 64) and 3x slower on an AVX-512-BF16 EPYC
# (B = 128, session 23).
orm_precision: auto
# true: the ORM streamed step by step as on a robot (the issue's online run). false: each ORM run once
# over each finished episode, which gives the same answers (it only observes) at a fraction of the
# cost: on a 2-core AVX-512 EPYC Table I took 1225 s with false (968 s with no ORM at all), and gave the
# same records as rescoring those rollouts (docs/training.md §5).
orm_online: true
# The shipped ORM reads each scene as itself and reflected about the centre line and averages the
# two answers (probe.orm.MirrorAveragedStream): on the 500-scene run of docs/results.md it was
# 0.013-0.041 IoU above the plain stage-3 model per row, at twice the ORM's streaming cost.
mirror_average: [orm]
# ... and filters its box over time, half-life 0.5 s (probe.orm.SmoothedStream): the box wobbles from
# step to step and Table I scores it at one step. 0.5 s was chosen on the seed-5 validation split (IoU
# at t_final 0.434 -> 0.454; docs/training.md, section 4); Table I rose by 0.005-0.021 per row.
smooth_half_life: {orm: 0.5}
keep_episodes: 2
figures: true
animations: 1
animation_stride: 5
torch_threads: 1
