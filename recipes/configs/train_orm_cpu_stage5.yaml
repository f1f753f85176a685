# probe run train_orm --config train_orm_cpu_stage5 ship_dir=probe/checkpoints/orm  (after train_orm_cpu_stage4)
# Stage 5 of the CPU ORM: fine-tunes the stage-4 model (init_from; stage 4 fine-tuned stage 3 on
# the training split of the seed-2 collection) on two fresh collections that stage 3 never saw,
# trained on as one:
#   probe run collect --config collect_cpu seed=2 output_dir=data/collect_cpu_seed2 curation.targets.multi_static=0
#   probe run collect --config collect_cpu seed=3 output_dir=data/collect_cpu_seed3 curation.targets.multi_static=0
# (each stopped at the time budget, then curated with n_trajectories=<collected>). The split is
# by scene seed, so the seed-2 validation trajectories stay out of training here as in stage 4,
# and `validation_init` in the manifest is the stage-4 model on trajectories it never saw.
# Against stage 4 (seed 2 alone, 5 epochs, +0.003 IoU): about twice the data, and trajectories
# shifted along the corridor (shift_x).
output_dir: outputs/train_orm_cpu_stage5
seed: 0
dataset_dir: [data/collect_cpu_seed2, data/collect_cpu_seed3]
selection: curated
init_from: outputs/train_orm_cpu_stage4/orm.pt
orm:
  input_set: D
  d_model: 128
  n_layers: 2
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
# Sized to the wall budget (~0.07 s per trajectory and epoch on 2 AVX2 cores, float32): the cosine
# schedule reaches lr_min before max_wall_minutes (a safety stop) would cut it.
epochs: 4
batch_size: 8
max_len: 1500
lr: 0.00006
lr_schedule: cosine
lr_min: 0.000005
lr_warmup_steps: 100
max_wall_minutes: 52.0
torch_threads: 2
resume: false
