# probe run eval_benchmark --config eval_benchmark_scripted
# No checkpoint needed: the open-loop trot walks straight ahead (a stand-in for π_nav over π_loc)
# and only the non-learned baseline is scored; set orm_checkpoint to add an ORM.
output_dir: outputs/eval_benchmark_scripted
seed: 3000
controller: scripted
scripted_speed: 0.3
orm_checkpoint: ""
baseline: true
difficulties: [easy, medium, hard]
n: 32
num_envs: 32
nthread: 2
time_limit: 30.0
keep_episodes: 1
figures: true
animations: 1
animation_stride: 5
