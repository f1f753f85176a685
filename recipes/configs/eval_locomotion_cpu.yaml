# probe run eval_locomotion --config eval_locomotion_cpu
output_dir: outputs/eval_locomotion
seed: 1000
controller: policy
checkpoint: probe/checkpoints/locomotion/pi_loc.pt
episodes: 100
push_episodes: 100
episode_s: 20.0
