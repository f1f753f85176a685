# probe run train_orm --config train_orm_cpu_wide  (after the seed-5 collection:
#   probe run collect --config collect_cpu seed=5 output_dir=data/collect_cpu_seed5 n_trajectories=5000
#   curation.targets.multi_static=0)
# The shipped stage-7 ORM made twice as wide: 256-d (heads of 128), feed-forward 1024, 3.2 M parameters
# (the paper's is 512-d). Why: stages 4-5 showed the 128-d model short of capacity rather than data (its
# training loss near the validation loss), and depth (stage 6) gave the largest gain of any stage.
# init_widen lays stage 7's weights out so that the wide model starts out computing what stage 7 did
# (probe.orm.widen_state_dict): its first validation is stage 7's own answer on this split.
# Result (session 18): no gain. Validation IoU at t_final 0.4209 -> 0.4213 after five epochs (mirror-
# averaged 0.4343 -> 0.4332), ~14 min an epoch on 2 AVX2 cores; the same schedule at 128-d (init_widen=false
# orm.d_model=128 orm.d_ff=512) 0.4200 / 0.4311. Kept as the reproducible experiment (docs/training.md, §4).
output_dir: outputs/train_orm_cpu_wide
seed: 0
dataset_dir: data/collect_cpu_seed5
selection: curated
init_from: probe/checkpoints/orm/orm.pt
init_widen: true
init_widen_noise: 0.01
orm:
  input_set: D
  d_model: 256
  n_layers: 4
  n_heads: 2
  d_ff: 1024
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
epochs: 5
batch_size: 8
max_len: 1500
# Between stage 6's 1e-4 (the new blocks then started from zero, and the first epoch dipped) and
# stage 7's 5e-5 (everything trained already).
lr: 0.00007
lr_schedule: cosine
lr_min: 0.000005
lr_warmup_steps: 100
max_wall_minutes: 110.0
torch_threads: 2
resume: false
checkpoint_every_steps: 100
