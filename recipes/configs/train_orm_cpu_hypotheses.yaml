# probe run train_orm --config train_orm_cpu_hypotheses  (after the seed-5 collection:
#   probe run collect --config collect_cpu seed=5 output_dir=data/collect_cpu_seed5 n_trajectories=5000
#   curation.targets.multi_static=0)
# The shipped stage-7 ORM with three box hypotheses per slot, fine-tuned by the winner-takes-all loss
# (probe.orm.ORMLoss) on a fresh collection. Why: in Hard scenes the single box of a static obstacle
# behind a pushed one is often placed between the corridor's two sides (the squared error's answer when
# the history cannot tell the side; docs/results.md, "What the gap is not"); three boxes can each commit.
# Each starts as stage 7's box, two of them shifted 0.5 m to either side, and the unshifted one is chosen
# at the start, so the first validation is stage 7's own answer on this split.
# Result (session 17): no gain. Every variant below ended below the same fine-tune with one box, and
# the scores never learnt which box wins (docs/training.md, §4). Kept as the reproducible experiment.
output_dir: outputs/train_orm_cpu_hypotheses
seed: 0
dataset_dir: data/collect_cpu_seed5
selection: curated
init_from: probe/checkpoints/orm/orm.pt
init_split_hypotheses: true
# Half a metre: the wrongly placed Hard statics sit a median 0.63 m off across the corridor. A first
# run with 0.3 m (and the decoder at lr) left the scores flat (max probability 0.38 of 3 after one
# epoch): boxes that close split the wins by the regression's own noise, which nothing predicts.
init_hypothesis_spread: 0.5
orm:
  input_set: D
  d_model: 128
  n_layers: 4
  n_heads: 2
  d_ff: 512
  decoder_hidden: 128
  n_slots: 3
  n_hypotheses: 3
  context: 1500
  # float32: bfloat16 autocast is ~10x slower on a CPU without native bfloat16 (AVX2 only).
  autocast_dtype: null
loss:
  alpha_pose: [80.0, 10.0, 20.0]
  alpha_hypothesis: 1.0
  # Pure winner-takes-all, with stage 7's box kept as box 0 and regressed at every step. One-epoch
  # probes (session 17; IoU at t_final of the chosen box on this split, 0.4209 at the start):
  #   ε 0.05, free boxes, spread 0.3 m, decoder at lr:       0.409
  #   ε 0.05, free boxes, spread 0.5 m, decoder at 10 × lr:  0.353
  #   ε 0,    free boxes, spread 0.5 m, decoder at 10 × lr:  0.394
  #   ε 0,    anchored,   spread 0.5 m, decoder at 10 × lr:  0.414   (this config, 5.5 min)
  #   the same over a five-epoch schedule (epochs=5):         0.354 after epoch 1, stopped
  #   one box (no hypotheses), decoder at lr:                0.420
  # Under Adam the ε share moves a losing box about as fast as a winning one, so ε > 0 pulls all
  # boxes to the mean. (The first two are epoch 1 of a five-epoch schedule, the others a one-epoch
  # schedule.) Box 0 was chosen at the end of 94-100 % of the windows: the scores stayed
  # near uniform (largest probability 0.38-0.50), though the best of the three boxes scores 0.46-0.51.
  hypothesis_epsilon: 0.0
  anchor_hypothesis: true
mode_oversampling:
  direct_static: 3.0
length_grouping: 16
mirror_prob: 0.5
shift_x: 0.3
epochs: 1
batch_size: 8
max_len: 1500
lr: 0.00005
# The scores start at zero and must learn from scratch; the rest is stage 7's.
decoder_lr_scale: 10.0
lr_schedule: cosine
lr_min: 0.000005
lr_warmup_steps: 100
max_wall_minutes: 15.0
torch_threads: 2
resume: false
checkpoint_every_steps: 100
