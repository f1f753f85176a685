# probe run train_orm --config train_orm_cpu_stage2 ship_dir=probe/checkpoints/orm  (after train_orm_cpu)
# Stage 2 of the shipped CPU ORM: fine-tunes the train_orm_cpu model (init_from) on two collections
# (seeds 0 and 1: probe run collect --config collect_cpu [seed=1 output_dir=data/collect_cpu_seed1])
# with the x error weighted up and a cosine schedule sized to the wall budget.
# Why alpha_pose x = 80: the pose targets are (x·0.25, y, yaw/π), so the authors' x weight 5 is
# 5·0.25² ≈ 0.31 per m² against y's 10, and our Table I x error at t_final was twice the paper's
# (0.27 m against 0.135 on Easy Movable) while a box is only 0.4 m deep along x. 80 makes it 5 per m².
# Measured from scratch on one thread each, side by side (same data, seed, schedule): validation
# IoU 0.254 / 0.250 after epochs 3 / 4 with x = 80 against 0.202 / 0.191 with x = 5 (x error
# 0.18 / 0.20 m against 0.25 / 0.25 m).
output_dir: outputs/train_orm_cpu_stage2
seed: 0
dataset_dir: [data/collect_cpu, data/collect_cpu_seed1]
selection: curated
# Stage 1's model (probe run train_orm --config train_orm_cpu). The shipped ORM started from stage
# 1's shipped file (git show fbc8dbb:probe/checkpoints/orm/orm.pt, SHA-256 c78ffe59ce917f22 as
# recorded in the manifest), which holds the same weights as this one.
init_from: outputs/train_orm_cpu/orm.pt
orm:
  input_set: D
  d_model: 128
  n_layers: 2
  n_heads: 2
  d_ff: 512
  decoder_hidden: 128
  n_slots: 3
  context: 1500
  autocast_dtype: bfloat16
loss:
  alpha_pose: [80.0, 10.0, 20.0]
mode_oversampling:
  direct_static: 3.0
length_grouping: 16
mirror_prob: 0.5
# ~3 min an epoch on 2 cores for the ~4000 training trajectories: 24 epochs fit the budget, so the
# cosine schedule reaches lr_min before max_wall_minutes (a safety stop) would cut it.
epochs: 24
batch_size: 8
max_len: 1500
lr: 0.0002
lr_schedule: cosine
lr_min: 0.00001
lr_warmup_steps: 200
max_wall_minutes: 85.0
torch_threads: 2
resume: false
