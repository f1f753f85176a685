# probe run train_orm --config train_orm_cpu_stage3 ship_dir=probe/checkpoints/orm  (after train_orm_cpu_stage2)
# Stage 3 of the shipped CPU ORM: fine-tunes the stage-2 model (init_from) on the same two
# collections after the seed-1 one grew (probe run collect --config collect_cpu seed=1
# output_dir=data/collect_cpu_seed1, resumed to 7984 episodes, then curated with
# n_trajectories=7984 curation.targets.multi_static=0: that collection has 2 multi_static episodes,
# and with the 0.1 % target they would have capped the curated set at 2000 of 7984 (the rarest
# targeted mode sets the total); without it, 5779 are kept).
# Why more data rather than more epochs: at the end of stage 2 the training loss (~0.9, with
# mirroring and oversampling) was half the validation loss (1.8), and validation IoU had flattened
# at 0.39-0.40 over the last six epochs of the cosine decay.
output_dir: outputs/train_orm_cpu_stage3
seed: 0
dataset_dir: [data/collect_cpu, data/collect_cpu_seed1]
selection: curated
# Stage 2's model; it holds the same weights as the stage-2 ship (the state dicts compare equal).
init_from: outputs/train_orm_cpu_stage2/orm.pt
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
# Sized to the wall budget: 4.5-7 min an epoch on 2 cores (host-dependent) for the ~8600 training
# trajectories (1071 steps of 8), so that the cosine schedule reaches lr_min before
# max_wall_minutes (a safety stop) would cut it.
epochs: 14
batch_size: 8
max_len: 1500
lr: 0.00015
lr_schedule: cosine
lr_min: 0.00001
lr_warmup_steps: 200
max_wall_minutes: 86.0
torch_threads: 2
resume: false
