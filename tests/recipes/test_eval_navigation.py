"""recipes/eval_navigation: the exploration mode, the statistics, the length bins, the policies together, the scene seeds,
the oracle row."""
import dataclasses
import json
from dataclasses import asdict

import pytest
import torch
from torchrl.envs.utils import ExplorationType, exploration_type

from probe.checkpoint import save_checkpoint
from probe.config import ConfigError
from probe.envs.factory import EnvConfig
from probe.policies.locomotion import LocoPolicy, LocoPolicyConfig
from probe.policies.navigation import NavPolicy, NavPolicyConfig
from recipes.eval_navigation import (Config, coverage, evaluate, main, oracle_comparison, scene_seed, success_by_length,
                                     summarize)
from probe.policies.hierarchy import build_hierarchy


@pytest.fixture
def loc_path(tmp_path) -> str:
    """A tiny untrained π_loc checkpoint."""
    loc_cfg = LocoPolicyConfig(actor_hidden=[16], critic_hidden=[16], adaptation_hidden=[16])
    path = str(tmp_path / "pi_loc.pt")
    save_checkpoint(path, "locomotion", {"policy": asdict(loc_cfg)}, {"policy": LocoPolicy(loc_cfg).state_dict()})
    return path


@pytest.mark.parametrize("deterministic, expected", [(True, ExplorationType.DETERMINISTIC),
                                                     (False, ExplorationType.RANDOM)])
def test_evaluate_runs_the_policy_in_the_chosen_exploration_mode(loc_path, deterministic, expected):
    nav_cfg = NavPolicyConfig(actor_hidden=[16], critic_hidden=[16])
    env_cfg = EnvConfig(task="navigation", num_envs=2, nthread=1, difficulty=["easy"], time_limit=60.0)
    h = build_hierarchy(env_cfg, 0, loc_checkpoint=loc_path, nav_policy=NavPolicy(nav_cfg, n_slots=3))
    env, actor = h.env, h.navigator
    seen = []

    def spy(td):
        seen.append(exploration_type())
        return actor(td)

    stats = evaluate(dataclasses.replace(h, navigator=spy), time_limit=3 * h.dt, deterministic=deterministic)
    assert seen == [expected] * 3
    # Three 25 Hz steps from the start pose reach no goal: nothing succeeded, nothing ended.
    assert stats["episodes"] == 2 and stats["success_rate"] == 0.0 and stats["mean_time_to_goal"] is None


def test_success_by_length_bins_episodes_by_the_movable_box_length():
    # Lengths 0.5, 0.7 | 0.9 | (none) | 1.7 (closed last bin); NaN (no movable box) falls in no bin.
    length = torch.tensor([0.5, 0.7, 0.9, 1.7, float("nan")])
    success = torch.tensor([True, False, True, False, True])
    bins = success_by_length(success, length, edges=(0.4, 0.8, 1.1, 1.4, 1.7))
    assert bins == {"0.4-0.8": {"success_rate": 0.5, "episodes": 2}, "0.8-1.1": {"success_rate": 1.0, "episodes": 1},
                    "1.1-1.4": {"success_rate": None, "episodes": 0}, "1.4-1.7": {"success_rate": 0.0, "episodes": 1}}


def test_scene_seed_depends_on_the_difficulty_not_its_place_in_the_list():
    # The default list (easy, medium, hard) keeps its seeds 2000, 2010, 2020; hard alone is still 2020.
    assert [scene_seed(2000, d) for d in ("easy", "medium", "hard")] == [2000, 2010, 2020]
    with pytest.raises(ConfigError, match="difficulties: unknown difficulty 'hardest'"):
        scene_seed(2000, "hardest")


def test_coverage_counts_scenes_solved_by_any_and_by_all_policies():
    # Four shared scenes: a solves 0 and 1, b solves 1 and 2; nobody solves 3.
    success = {"a": torch.tensor([True, True, False, False]), "b": torch.tensor([False, True, True, False])}
    length = torch.tensor([0.5, 0.5, 1.5, 1.5])
    c = coverage(success, length)
    assert c["policies"] == ["a", "b"] and c["episodes"] == 4
    assert c["any_policy_success_rate"] == 0.75 and c["all_policies_success_rate"] == 0.25
    by_length = c["any_policy_success_by_movable_length"]
    assert by_length["0.4-0.8"] == {"success_rate": 1.0, "episodes": 2}
    assert by_length["1.4-1.7"] == {"success_rate": 0.5, "episodes": 2}


def test_summarize_reads_the_per_episode_tensors():
    # Two episodes: one reached the goal at 10 s passing on +y; one fell before passing anything.
    episodes = {"success": torch.tensor([True, False]), "fell": torch.tensor([False, True]),
                "touched": torch.tensor([True, False]), "t_goal": torch.tensor([10.0, float("nan")]),
                "side": torch.tensor([1.0, float("nan")]), "movable_length": torch.tensor([0.6, float("nan")]),
                "movable_shift": torch.tensor([0.3, float("nan")]), "passage_gain": torch.tensor([0.25, float("nan")])}
    stats = summarize(episodes)
    assert stats["success_rate"] == 0.5 and stats["interaction_rate"] == 0.5 and stats["fall_rate"] == 0.5
    assert stats["mean_time_to_goal"] == 10.0 and stats["left_pass_share"] == 1.0 and stats["episodes"] == 2
    # Only the first scene has a movable box, and it went 0.3 m > 0.1 m: pushed.
    assert stats["push_share"] == 1.0 and stats["mean_passage_gain"] == 0.25
    assert stats["success_by_movable_length"]["0.4-0.8"] == {"success_rate": 1.0, "episodes": 1}


def test_main_writes_metrics_and_what_the_policies_solve_together(tmp_path, loc_path):
    policies = {}
    for pid in ("a", "b"):
        nav = NavPolicy(NavPolicyConfig(actor_hidden=[16], critic_hidden=[16]), n_slots=3)
        policies[pid] = str(tmp_path / f"{pid}.pt")
        save_checkpoint(policies[pid], "navigation", {"policy": nav.config_dict()}, {"policy": nav.state_dict()})
    out = tmp_path / "out"
    main(Config(output_dir=str(out), loc_checkpoint=loc_path, policies=policies, difficulties=["medium"],
                episodes=2, time_limit=0.2, nthread=1))
    metrics = json.loads((out / "metrics.json").read_text())
    together = json.loads((out / "coverage.json").read_text())
    assert set(metrics) == {"a", "b"} and set(metrics["a"]) == {"medium"}
    # 0.2 s reaches no goal: nothing is solved by either policy, and both met the same two scenes.
    assert together["medium"]["policies"] == ["a", "b"] and together["medium"]["episodes"] == 2
    assert together["medium"]["any_policy_success_rate"] == 0.0


def _nav_checkpoint(path, privileged_actor: bool = False) -> str:
    nav = NavPolicy(NavPolicyConfig(actor_hidden=[16], critic_hidden=[16], privileged_actor=privileged_actor), n_slots=3)
    save_checkpoint(str(path), "navigation", {"policy": nav.config_dict()}, {"policy": nav.state_dict()})
    return str(path)


def test_oracle_comparison_is_the_hard_success_ratio_against_0_85():
    # Oracle 0.5: 0.425 is 0.85 of it (the target, met), 0.4 is 0.8 (not met), 0.6 is 1.2.
    assert oracle_comparison(0.425, 0.5) == {"hard_success_vs_oracle": 0.85, "meets_oracle_target": True}
    assert oracle_comparison(0.4, 0.5) == {"hard_success_vs_oracle": 0.8, "meets_oracle_target": False}
    assert oracle_comparison(0.6, 0.5) == {"hard_success_vs_oracle": 1.2, "meets_oracle_target": True}
    # 119 / 500 against 140 / 500: 0.85 exactly, though 119 / 500 < 0.85 * (140 / 500) in floating point.
    assert 119 / 500 < 0.85 * (140 / 500) and oracle_comparison(119 / 500, 140 / 500)["meets_oracle_target"] is True
    # An oracle that solves nothing: no ratio, and 0 >= 0.85 × 0.
    assert oracle_comparison(0.0, 0.0) == {"hard_success_vs_oracle": None, "meets_oracle_target": True}


def test_main_writes_the_oracle_row_and_each_blind_policys_ratio(tmp_path, loc_path):
    torch.manual_seed(0)
    a = _nav_checkpoint(tmp_path / "a.pt")
    oracle = _nav_checkpoint(tmp_path / "oracle.pt", privileged_actor=True)
    out = tmp_path / "out"
    main(Config(output_dir=str(out), loc_checkpoint=loc_path, policies={"a": a}, oracle=oracle,
                difficulties=["easy", "hard"], episodes=2, time_limit=0.2, nthread=1))
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"a", "oracle"} and set(metrics["oracle"]) == {"easy", "hard"}
    assert metrics["oracle"]["hard"]["episodes"] == 2
    assert set(metrics["a"]) == {"easy", "hard", "hard_success_vs_oracle", "meets_oracle_target"}
    blind_hard, oracle_hard = metrics["a"]["hard"]["success_rate"], metrics["oracle"]["hard"]["success_rate"]
    assert metrics["a"]["hard_success_vs_oracle"] == (blind_hard / oracle_hard if oracle_hard else None)
    assert metrics["a"]["meets_oracle_target"] == (blind_hard >= 0.85 * oracle_hard)
    # 0.2 s reaches no goal: neither solves a scene, so there is no ratio and 0 >= 0.85 × 0 meets the target.
    assert (blind_hard, oracle_hard, metrics["a"]["hard_success_vs_oracle"]) == (0.0, 0.0, None)
    # coverage.json counts the blind policies only.
    together = json.loads((out / "coverage.json").read_text())
    assert together["hard"]["policies"] == ["a"] and together["easy"]["policies"] == ["a"]


def test_main_refuses_the_oracle_among_the_blind_policies_and_a_blind_oracle(tmp_path, loc_path):
    a = _nav_checkpoint(tmp_path / "a.pt")
    oracle = _nav_checkpoint(tmp_path / "oracle.pt", privileged_actor=True)
    cfg = Config(output_dir=str(tmp_path / "out"), loc_checkpoint=loc_path, policies={"a": a, "o": oracle},
                 difficulties=["easy"], episodes=2, time_limit=0.2, nthread=1, ship_dir=str(tmp_path / "ship"))
    # Refused before anything runs: nothing is evaluated, written or shipped.
    with pytest.raises(ConfigError, match=r"policies\.o: .*oracle\.pt is a sighted oracle π_nav .*pass it as oracle="):
        main(cfg)
    with pytest.raises(ConfigError, match=r"oracle: .*a\.pt is a blind π_nav"):
        main(dataclasses.replace(cfg, policies={"a": a}, oracle=a))
    with pytest.raises(ConfigError, match="policies: 'oracle' names the oracle's row"):
        main(dataclasses.replace(cfg, policies={"oracle": a}, oracle=oracle))
    assert not (tmp_path / "ship").exists() and not (tmp_path / "out").exists()
