# probe run train_orm --config train_orm_cpu
# A 128-d, 2-layer ORM on the CPU dataset (probe run collect --config collect_cpu), bf16 autocast:
# benchmarks/orm.py measures bf16 against float32 (this CPU has AMX; without it bf16 may be slower).
# Whole episodes (up to 60 s = 1500 steps at 25 Hz), so the model sees every position the streaming
# ORM meets online. Episodes last 9-60 s, so batches of similar length (length_grouping) and both
# cores: measured on the CPU dataset, 7.6k valid tokens/s ungrouped on one thread, 16.3k grouped on
# one, 25.5k grouped on two (B=8, 24 steps each).
output_dir: outputs/train_orm_cpu
seed: 0
dataset_dir: data/collect_cpu
selection: curated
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
# The first obstacle touched is movable in ~85 % of curated trajectories (a static box comes first
# only in direct_static ones), so slot 0 learns "movable" from its index: oversample them so that
# ~35 % of slot-0 obstacles are static. Curation cannot add these: it keeps every one already.
mode_oversampling:
  direct_static: 3.0
length_grouping: 16
# Half the training trajectories reflected about the corridor's centre line (probe.data.MirrorCorridor).
mirror_prob: 0.5
epochs: 60
batch_size: 8
max_len: 1500
lr: 0.0003
max_wall_minutes: 110.0  # the issue allows 2 h; stops after the first epoch past this
torch_threads: 2
resume: false
