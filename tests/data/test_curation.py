"""Contact-mode classification and balancing, against hand-computed expectations."""
import numpy as np
import pytest
import torch

from probe.data.curation import CONTACT_MODES, balance, contact_mode, curation_report, format_report

# Slots: [movable, static, static]
STATIC = [False, True, True]
CASES = [
    # touched,   direct,     present,    mode
    ([0, 0, 0], [0, 0, 0], [1, 1, 1], "none"),
    ([1, 0, 0], [1, 0, 0], [1, 1, 1], "direct_movable"),
    ([1, 0, 0], [0, 0, 0], [1, 1, 1], "other"),  # the movable moved without a push
    ([0, 1, 0], [0, 1, 0], [1, 1, 1], "direct_static"),
    ([0, 1, 1], [0, 1, 1], [1, 1, 1], "multi_static"),
    ([0, 1, 1], [0, 1, 0], [1, 1, 1], "other"),  # a static reached through nothing the robot pushed
    ([1, 1, 0], [1, 0, 0], [1, 1, 1], "movable_indirect_static"),
    ([1, 1, 1], [1, 0, 0], [1, 1, 1], "movable_indirect_static"),
    ([1, 1, 1], [1, 1, 0], [1, 1, 1], "movable_direct_static"),
    ([1, 1, 0], [1, 1, 0], [1, 1, 1], "movable_direct_static"),
    ([1, 1, 0], [0, 1, 0], [1, 1, 1], "other"),
    ([0, 1, 0], [0, 1, 0], [1, 0, 1], "none"),  # the touched slot is absent
    ([0, 0, 0], [1, 0, 0], [1, 1, 1], "none"),  # direct without touch is not a touch
    ([0, 1, 0], [0, 1, 0], [0, 1, 0], "direct_static"),  # Easy scene with a static box
]


@pytest.mark.parametrize("touched, direct, present, mode", CASES)
def test_contact_mode_hand_computed(touched, direct, present, mode):
    got = contact_mode(np.array(touched, bool), np.array(direct, bool), np.array(STATIC), np.array(present, bool))
    assert CONTACT_MODES[int(got)] == mode


def test_contact_mode_batched_and_torch():
    t = torch.tensor([c[0] for c in CASES], dtype=torch.bool)
    d = torch.tensor([c[1] for c in CASES], dtype=torch.bool)
    p = torch.tensor([c[2] for c in CASES], dtype=torch.bool)
    s = torch.tensor([STATIC] * len(CASES))
    got = contact_mode(t, d, s, p)
    assert isinstance(got, torch.Tensor) and got.shape == (len(CASES),)
    assert [CONTACT_MODES[i] for i in got.tolist()] == [c[3] for c in CASES]


def _modes(counts: dict) -> np.ndarray:
    return np.concatenate([np.full(n, CONTACT_MODES.index(m)) for m, n in counts.items()])


def test_balance_hand_computed():
    modes = _modes({"none": 10, "direct_movable": 4, "direct_static": 2, "other": 5})
    kept, used = balance(modes, {"none": 1, "direct_movable": 1, "direct_static": 0.5}, seed=0)
    # targets 0.4 / 0.4 / 0.2: K = min(10/0.4, 4/0.4, 2/0.2) = 10 -> 4 + 4 + 2
    assert used == pytest.approx({"none": 0.4, "direct_movable": 0.4, "direct_static": 0.2})
    got = np.bincount(modes[kept], minlength=len(CONTACT_MODES))
    assert got[CONTACT_MODES.index("none")] == 4
    assert got[CONTACT_MODES.index("direct_movable")] == 4
    assert got[CONTACT_MODES.index("direct_static")] == 2
    assert got[CONTACT_MODES.index("other")] == 0
    assert len(set(kept.tolist())) == len(kept) and np.all(np.diff(kept) > 0)
    again, _ = balance(modes, {"none": 1, "direct_movable": 1, "direct_static": 0.5}, seed=0)
    assert np.array_equal(kept, again)
    targets = {"none": 1, "direct_movable": 1, "direct_static": 0.5}
    other_seed = {tuple(balance(modes, targets, seed=s)[0]) for s in range(5)}
    assert len(other_seed) > 1  # which "none" rows are kept depends on the seed


def test_balance_leaves_out_modes_never_collected():
    modes = _modes({"none": 10, "other": 3})
    kept, used = balance(modes, {"none": 1, "multi_static": 1}, seed=0)
    assert used == {"none": 1.0} and len(kept) == 10


def test_balance_rejects_bad_targets():
    with pytest.raises(ValueError, match="unknown contact mode.*'nope'"):
        balance(np.zeros(3, int), {"nope": 1}, seed=0)
    with pytest.raises(ValueError, match=">= 0"):
        balance(np.zeros(3, int), {"none": -1}, seed=0)
    with pytest.raises(ValueError, match="> 0"):
        balance(np.zeros(3, int), {"none": 0}, seed=0)


def test_report_histograms_and_text():
    modes = _modes({"none": 4, "direct_movable": 2})
    diff = np.array([0, 0, 1, 1, 0, 1])
    pol = np.array([0, 1, 0, 1, 0, 0])
    kept, used = balance(modes, {"none": 1, "direct_movable": 1}, seed=0)
    r = curation_report(modes, diff, pol, kept, ["easy", "hard"], ["a", "b"], used, {"none": 1, "direct_movable": 1}, 3)
    assert r["before"]["per_difficulty"]["easy"]["none"] == 2 and r["before"]["per_difficulty"]["hard"]["none"] == 2
    assert r["before"]["per_difficulty"]["easy"]["direct_movable"] == 1
    assert r["before"]["per_policy"]["a"]["direct_movable"] == 2
    assert r["before"]["policy_share"] == {"a": pytest.approx(4 / 6), "b": pytest.approx(2 / 6)}
    assert r["n_after"] == 4 and r["after"]["total"]["none"] == 2 and r["after"]["total"]["direct_movable"] == 2
    text = format_report(r)
    assert "before curation: 6 trajectories" in text and "after curation: 4 trajectories" in text
    assert "policy share" in text and "dropped physics blow-ups: 3" in text
