# probe run train_orm --config train_orm_cpu_stage6 ship_dir=probe/checkpoints/orm  (after train_orm_cpu_stage5)
# Stage 6 of the CPU ORM: the stage-5 model deepened from 2 to 4 blocks (the paper's depth) and
# trained on the same two collections and split as stage 5. Stage 5's training loss with the
# augmentations (1.2-1.5) had come close to its validation loss (1.61) and twice the fresh data
# gained 0.004 IoU: short of capacity, not of data. init_deepen appends the two new blocks as the
# identity, so the run starts from stage 5's function (validation_init = stage 5) instead of from
# scratch, which the CPU budget could not afford.
output_dir: outputs/train_orm_cpu_stage6
seed: 0
dataset_dir: [data/collect_cpu_seed2, data/collect_cpu_seed3]
selection: curated
init_from: outputs/train_orm_cpu_stage5/orm.pt
init_deepen: true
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
# ±0.3 m along the corridor (probe.data.ShiftCorridor). The stage-3 model already places boxes
# mostly from where the robot met them: shifting its validation inputs by +0.25 / −0.25 / +0.5 m
# moved IoU from 0.415 to 0.410 / 0.395 / 0.375, so the shift adds variety without a new task.
shift_x: 0.3
# Sized to the wall budget (~0.12 s per trajectory and epoch at 4 blocks on 2 AVX2 cores, float32):
# the cosine schedule reaches lr_min before max_wall_minutes (a safety stop) would cut it. The
# peak rate is above stage 5's (6e-5) since half the blocks start untrained.
epochs: 4
batch_size: 8
max_len: 1500
lr: 0.0001
lr_schedule: cosine
lr_min: 0.000005
lr_warmup_steps: 100
max_wall_minutes: 80.0
torch_threads: 2
resume: false
