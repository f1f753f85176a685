# probe run train_orm --config train_orm_cpu_stage7 ship_dir=probe/checkpoints/orm  (after train_orm_cpu_stage6)
# Stage 7 of the CPU ORM: the shipped stage-6 model (4 blocks) trained on for four more epochs on the
# same two collections and split. Stage 6's validation loss was still falling when its four-epoch
# schedule ended (1.593 -> 1.562 over its last epoch), so a second, lower cosine follows it.
# Measured: 59.3 min on 2 AVX2 cores (~13.5 min per epoch plus validation); resume=true continues a killed run.
output_dir: outputs/train_orm_cpu_stage7
seed: 0
dataset_dir: [data/collect_cpu_seed2, data/collect_cpu_seed3]
selection: curated
init_from: outputs/train_orm_cpu_stage6/orm.pt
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
# Peak below stage 6's 1e-4: every block is trained now, and stage 6 dipped for an epoch at 1e-4.
epochs: 4
batch_size: 8
max_len: 1500
lr: 0.00005
lr_schedule: cosine
lr_min: 0.000005
lr_warmup_steps: 100
max_wall_minutes: 80.0
torch_threads: 2
resume: false
# A checkpoint every 100 steps (~1.5 min): a kill loses minutes, not a 16-minute epoch.
checkpoint_every_steps: 100
