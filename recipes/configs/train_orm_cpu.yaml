# probe run train_orm --config train_orm_cpu
# A 128-d, 2-layer ORM on the CPU dataset (probe run collect --config collect_cpu), bf16 autocast.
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
epochs: 5
batch_size: 16
max_len: 750
lr: 0.0001
resume: false
