# probe run train_orm --config train_orm_cpu
# The CPU ORM from scratch in one run, on the dataset of `probe run collect --config collect_cpu`
# (30 K trajectories, seed 0, curated). What the findings say works (docs/findings.md): 4 blocks,
# the x error weighted up and the rotated-IoU term, reflection and shift about the corridor, batches
# grouped by length, a cosine schedule, and the deployed settings (mirror averaging, 0.5 s filter)
# in validation. Half the training trajectories degraded as a Go1 records them, so that the model
# serves real logs without losing its clean Table I. float32: resumable on any CPU (bfloat16 autocast
# is ~10x slower where it is emulated).
output_dir: outputs/train_orm_cpu
seed: 0
dataset_dir: data/collect_cpu
selection: curated
orm:
  input_set: D
  d_model: 128
  n_layers: 4
  n_heads: 2
  d_ff: 512
  decoder_hidden: 128
  n_slots: 3
  context: 1500
  autocast_dtype: null
loss:
  alpha_pose: [80.0, 10.0, 20.0]
  alpha_iou: 32.0
# The first obstacle touched is movable in ~85 % of curated trajectories (a static box comes first
# only in direct_static ones), so slot 0 learns "movable" from its index: oversample them so that
# ~35 % of slot-0 obstacles are static. Curation cannot add these: it keeps every one already.
mode_oversampling:
  direct_static: 3.0
length_grouping: 16
mirror_prob: 0.5
shift_x: 0.3
sensor_realism: {}
sensor_realism_prob: 0.5
epochs: 5  # ~28 min each on 2 quiet cores (2421 steps of 8 and the validation)
batch_size: 8
max_len: 1500
lr: 0.0003
lr_schedule: cosine
lr_min: 0.00001
lr_warmup_steps: 200
max_wall_minutes: 225.0  # with the collection (~1.7-2.2 h) within the 6 h of the 2 cores
torch_threads: 2
resume: false  # resume=true continues a killed run (the pipeline sets it itself)
checkpoint_every_steps: 200
