# probe run train_orm --config train_orm_cpu_stage8  (after train_orm_cpu_stage7 and the seed-4 collection:
#   probe run collect --config collect_cpu seed=4 output_dir=data/collect_cpu_seed4 n_trajectories=5360
#   curation.targets.multi_static=0)
# Stage 8 of the CPU ORM: the stage-7 model trained on the seed-2, -3 and -4 collections for three epochs,
# on a new split of the three (2285 validation obstacles). Measured (session 14): ~15 min per epoch on
# 2 AVX2 cores; validation IoU at t_final 0.4216 (stage 7) -> 0.4142, 0.4233, 0.4271; mirror-averaged
# 0.4345 -> 0.4371. Not shipped: +0.003 mirrored, and Table I has not been run with it.
output_dir: outputs/train_orm_cpu_stage8
seed: 0
dataset_dir: [data/collect_cpu_seed2, data/collect_cpu_seed3, data/collect_cpu_seed4]
selection: curated
init_from: outputs/train_orm_cpu_stage7/orm.pt
orm:
  input_set: D
  d_model: 128
  n_layers: 4
  n_heads: 2
  d_ff: 512
  decoder_hidden: 128
  n_slots: 3
  context: 1500
  # float32: bfloat16 autocast is ~10x slower on a CPU without native bfloat16 (AVX2 only).
  autocast_dtype: null
loss:
  alpha_pose: [80.0, 10.0, 20.0]
mode_oversampling:
  direct_static: 3.0
length_grouping: 16
mirror_prob: 0.5
shift_x: 0.3
epochs: 3
batch_size: 8
max_len: 1500
lr: 0.00005
lr_schedule: cosine
lr_min: 0.000005
lr_warmup_steps: 100
max_wall_minutes: 85.0
torch_threads: 2
resume: false
checkpoint_every_steps: 100
