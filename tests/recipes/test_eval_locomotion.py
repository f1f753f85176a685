import json

from recipes.eval_locomotion import Config, main


def test_scripted_trot_evaluation_writes_metrics(tmp_path):
    cfg = Config(output_dir=str(tmp_path), controller="trot", episodes=2, push_episodes=2, episode_s=1.0, nthread=1)
    main(cfg)
    m = json.load(open(tmp_path / "metrics.json"))
    for key in ("lin_vel_error", "yaw_rate_error", "fall_rate", "push_fall_rate", "lin_vel_error_cycle"):
        assert key in m
    assert 0.0 <= m["fall_rate"] <= 1.0 and m["lin_vel_error"] > 0
