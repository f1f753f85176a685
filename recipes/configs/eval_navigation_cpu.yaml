# probe run eval_navigation --config eval_navigation_cpu
output_dir: outputs/eval_navigation
seed: 2000
loc_checkpoint: probe/checkpoints/locomotion/pi_loc.pt
policies:
  nav1: probe/checkpoints/navigation/nav1.pt
  nav2: probe/checkpoints/navigation/nav2.pt
  nav3: probe/checkpoints/navigation/nav3.pt
difficulties: [easy, medium, hard]
episodes: 200
time_limit: 60.0
# The sighted oracle's row (the Hard target's reference), e.g. oracle=outputs/train_navigation_cpu_oracle/checkpoint.pt
oracle: ""
