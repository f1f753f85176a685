# probe run pipeline --config pipeline_cpu
# Every shipped checkpoint rebuilt from nothing on 2 cores, in order: π_loc (trained, evaluated and
# shipped by eval_locomotion), the three π_nav over it (evaluated and shipped by eval_navigation), the
# dataset from them, the ORM (shipped by train_orm), Table I and the demo's figures. Each stage is one
# shipped _cpu config; the overrides below only wire each stage's inputs to the outputs before it.
# Budgets are the configs': π_loc ≤ 85 min, each π_nav 90 min, the dataset 30 K trajectories (~1.7 h
# at 18.5k/h), the ORM ≤ 225 min, Table I about 20 min; rerun the same command after a kill.
# It ships into probe/checkpoints (pass checkpoint_dir=outputs/pipeline_cpu/checkpoints to leave the
# package's checkpoints alone).
output_dir: outputs/pipeline_cpu
seed: 0
checkpoint_dir: probe/checkpoints
data_dir: data/pipeline_cpu
stages:
  train_locomotion:
    recipe: train_locomotion
    config: train_locomotion_cpu
    outputs: [checkpoint.pt]
    frames: checkpoint.pt:meta.frames
  eval_locomotion:  # ships π_loc
    recipe: eval_locomotion
    config: eval_locomotion_cpu
    overrides:
      checkpoint: ${stages.train_locomotion.output_dir}/checkpoint.pt
      ship_dir: ${checkpoint_dir}/locomotion
    outputs: [metrics.json, "${checkpoint_dir}/locomotion/pi_loc.pt"]
    figures:
      lin_vel_error: "metrics.json:lin_vel_error"
      yaw_rate_error: "metrics.json:yaw_rate_error"
      fall_rate: "metrics.json:fall_rate"
      push_fall_rate: "metrics.json:push_fall_rate"
  train_navigation_1:
    recipe: train_navigation
    config: train_navigation_cpu_1
    overrides:
      loc_checkpoint: ${checkpoint_dir}/locomotion/pi_loc.pt
    outputs: [checkpoint.pt]
    frames: checkpoint.pt:meta.frames
  train_navigation_2:
    recipe: train_navigation
    config: train_navigation_cpu_2
    overrides:
      loc_checkpoint: ${checkpoint_dir}/locomotion/pi_loc.pt
    outputs: [checkpoint.pt]
    frames: checkpoint.pt:meta.frames
  train_navigation_3:
    recipe: train_navigation
    config: train_navigation_cpu_3
    overrides:
      loc_checkpoint: ${checkpoint_dir}/locomotion/pi_loc.pt
    outputs: [checkpoint.pt]
    frames: checkpoint.pt:meta.frames
  eval_navigation:  # ships the three π_nav
    recipe: eval_navigation
    config: eval_navigation_cpu
    overrides:
      loc_checkpoint: ${checkpoint_dir}/locomotion/pi_loc.pt
      policies:
        nav1: ${stages.train_navigation_1.output_dir}/checkpoint.pt
        nav2: ${stages.train_navigation_2.output_dir}/checkpoint.pt
        nav3: ${stages.train_navigation_3.output_dir}/checkpoint.pt
      ship_dir: ${checkpoint_dir}/navigation
    outputs: [metrics.json, coverage.json, "${checkpoint_dir}/navigation/nav1.pt",
              "${checkpoint_dir}/navigation/nav2.pt", "${checkpoint_dir}/navigation/nav3.pt"]
    figures:
      nav1_hard_success: "metrics.json:nav1.hard.success_rate"
      nav2_hard_success: "metrics.json:nav2.hard.success_rate"
      nav3_hard_success: "metrics.json:nav3.hard.success_rate"
      any_policy_hard_success: "coverage.json:hard.any_policy_success_rate"
  collect:  # the dataset, from the shipped π_nav over the shipped π_loc; regenerated from its seed if missing
    recipe: collect
    config: collect_cpu
    overrides:
      output_dir: ${data_dir}/collect
      policies:
        - id: nav1
          controller: "probe.policies.controller:make_hierarchy_controller"
          checkpoint: ${checkpoint_dir}/navigation/nav1.pt
          params: {loc_checkpoint: "${checkpoint_dir}/locomotion/pi_loc.pt"}
        - id: nav2
          controller: "probe.policies.controller:make_hierarchy_controller"
          checkpoint: ${checkpoint_dir}/navigation/nav2.pt
          params: {loc_checkpoint: "${checkpoint_dir}/locomotion/pi_loc.pt"}
        - id: nav3
          controller: "probe.policies.controller:make_hierarchy_controller"
          checkpoint: ${checkpoint_dir}/navigation/nav3.pt
          params: {loc_checkpoint: "${checkpoint_dir}/locomotion/pi_loc.pt"}
    outputs: [.]  # the dataset folder (hashed by its manifest and curation)
    frames: collect_summary.json:totals.frames
    figures:
      trajectories: "collect_summary.json:totals.trajectories"
      curated: "collect_summary.json:curated"
  train_orm:  # ships the ORM
    recipe: train_orm
    config: train_orm_cpu
    overrides:
      dataset_dir: ${stages.collect.output_dir}
      ship_dir: ${checkpoint_dir}/orm
    outputs: [orm.pt, metrics.json, "${checkpoint_dir}/orm/orm.pt"]
    figures:
      epochs: "metrics.json:epochs"
      iou_final: "metrics.json:validation.iou_final"
      iou_final_smoothed: "metrics.json:validation.iou_final_smoothed"
  eval_benchmark:  # Table I with the checkpoints shipped above
    recipe: eval_benchmark
    config: eval_benchmark_cpu
    overrides:
      loc_checkpoint: ${checkpoint_dir}/locomotion/pi_loc.pt
      nav_checkpoints:
        - ${checkpoint_dir}/navigation/nav1.pt
        - ${checkpoint_dir}/navigation/nav2.pt
        - ${checkpoint_dir}/navigation/nav3.pt
      orm_checkpoint: ${checkpoint_dir}/orm/orm.pt
    outputs: [metrics.json, table.md]
    figures: {table: "metrics.json:table"}
  demo:  # probe demo's figures from the shipped checkpoints
    recipe: demo
    overrides:
      checkpoint_dir: ${checkpoint_dir}
    outputs: [reconstruction.png, animation.gif, metrics.json]
    figures:
      outcome: "metrics.json:outcome"
      obstacles: "metrics.json:obstacles"
