# probe run train_orm --config train_orm_paper
# The paper's ORM (4 blocks, 2 heads, 512-d, 2-layer MLP decoder; 20 epochs, batch 16): sized for a GPU.
output_dir: outputs/train_orm_paper
seed: 0
dataset_dir: data/collect_large
selection: curated
orm:
  input_set: D
  d_model: 512
  n_layers: 4
  n_heads: 2
  d_ff: 2048
  decoder_hidden: 512
  n_slots: 3
  context: 1500
# The first obstacle touched is movable in ~85 % of curated trajectories (a static box comes first
# only in direct_static ones), so slot 0 learns "movable" from its index: oversample them so that
# ~35 % of slot-0 obstacles are static. Curation cannot add these: it keeps every one already.
mode_oversampling:
  direct_static: 3.0
epochs: 20
batch_size: 16
max_len: 1500
lr: 0.0001
# The model, its optimiser and each sampled batch on the GPU (bfloat16 autocast there); sampling and
# augmentation on the CPU. Refused at launch where torch finds no CUDA device (device=cpu runs it there).
device: cuda
resume: false
