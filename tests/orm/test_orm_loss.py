"""ORMLoss against hand-computed values, masking, slot reordering, keys and errors."""
import math

import pytest
import torch
from tensordict import TensorDict

from probe.orm import ORM, ORMLoss, normalize_targets

LN2 = math.log(2.0)


def softplus(x):
    return math.log1p(math.exp(x))


def _hand_batch():
    """B=1, T=4, N=2; step 3 is padding; obstacle 0 touched at t=1..3 (window {1, 2}), obstacle 1 never."""
    B, T, N = 1, 4, 2
    mask = torch.tensor([[True, True, True, False]])
    contact = torch.zeros(B, T, N, dtype=torch.bool)
    contact[0, 1:, 0] = True
    static = torch.ones(B, T, N, dtype=torch.bool)
    pose = torch.full((B, T, N, 3), float("nan"))  # labels outside a window may be garbage
    pose[0, 1, 0] = torch.tensor([0.4, 0.1, 3.0])
    pose[0, 2, 0] = torch.tensor([0.8, 0.0, 0.0])
    size = torch.full((B, T, N, 2), float("nan"))
    size[0, 1:3, 0] = torch.tensor([0.34, 1.7])
    contact_logit = torch.zeros(B, T, N)
    static_logit = torch.zeros(B, T, N)
    static_logit[0, 1, 0], static_logit[0, 2, 0] = 2.0, -1.0
    pose_norm = torch.zeros(B, T, N, 3)
    pose_norm[0, 1, 0] = torch.tensor([0.1, 0.0, -0.95])
    pose_norm[0, 3] = 100.0  # a padded step: must not count
    size_norm = torch.zeros(B, T, N, 2)
    return TensorDict(
        {
            "mask": mask,
            "obstacles": {"contact": contact, "static": static, "pose": pose, "size": size},
            "orm": {
                "contact_logit": contact_logit.requires_grad_(),
                "static_logit": static_logit.requires_grad_(),
                "pose_norm": pose_norm.requires_grad_(),
                "size_norm": size_norm.requires_grad_(),
            },
        },
        [B, T],
    )


# Hand computation (normalised units: x·0.25, y, yaw/π, (w, l)/1.7; weights x 5, y 10, yaw 20, size 1.5+1.5):
#   static: (BCE(1, 2) + BCE(1, −1)) / 2 = (softplus(−2) + softplus(1)) / 2
#   pose t=1: e = (0, −0.1, wrap(−0.95 − 3/π)) = (0, −0.1, 0.09507); 10·0.01 + 20·0.09507²
#   pose t=2: e = (−0.2, 0, 0); 5·0.04 = 0.2          → mean over the 2 window steps
#   size: e = (−0.2, −1.0) both steps; 1.5·(0.04 + 1) = 1.56
#   contact (whole trajectory): 2 slots × mean over 3 valid steps of ln 2, × 1/3
YAW_E = -0.95 - 3.0 / math.pi + 2.0
EXPECTED = {
    "loss_static": (softplus(-2.0) + softplus(1.0)) / 2,
    "loss_pose": ((10 * 0.01 + 20 * YAW_E**2) + 5 * 0.04) / 2,
    "loss_size": 1.5 * (0.04 + 1.0),
    "loss_contact": 2 * LN2 / 3,
}


def test_hand_computed_values():
    td = _hand_batch()
    out = ORMLoss()(td)
    for k, v in EXPECTED.items():
        assert out[k].item() == pytest.approx(v, rel=1e-5), k
    assert out["n_touched"].item() == 1.0
    assert YAW_E == pytest.approx(0.0950703, abs=1e-6)  # the yaw error was wrapped


def test_contact_inside_window_only():
    out = ORMLoss(contact_over_trajectory=False)(_hand_batch())
    assert out["loss_contact"].item() == pytest.approx(LN2 / 3, rel=1e-5)  # mean BCE over obstacle 0's window


def test_alpha_weights():
    out = ORMLoss(alpha_contact=1.0, alpha_static=2.0, alpha_pose=3.0, alpha_size=(1.0, 0.0))(_hand_batch())
    assert out["loss_static"].item() == pytest.approx(2 * EXPECTED["loss_static"], rel=1e-5)
    # a float α is α·MSE: α/3 per coordinate
    pose = ((0.01 + YAW_E**2) + 0.04) / 2
    assert out["loss_pose"].item() == pytest.approx(pose, rel=1e-5)
    assert out["loss_size"].item() == pytest.approx(0.04, rel=1e-5)
    assert out["loss_contact"].item() == pytest.approx(2 * LN2, rel=1e-5)
    with pytest.raises(ValueError, match="alpha_pose"):
        ORMLoss(alpha_pose=(1.0, 2.0))


def test_mean_over_batch_and_finite_grads():
    td = _hand_batch()
    # A second trajectory with no contact at all contributes 0 to the windowed terms.
    td2 = torch.cat([td, td.clone()], 0)
    td2["obstacles", "contact"][1] = False
    td2 = td2.apply(lambda x: x.detach().requires_grad_() if x.is_floating_point() else x)
    out = ORMLoss()(td2)
    for k in ("loss_static", "loss_pose", "loss_size"):
        assert out[k].item() == pytest.approx(EXPECTED[k] / 2, rel=1e-5), k
    total = sum(v for k, v in out.items() if k.startswith("loss_"))
    total.backward()
    for k in ("contact_logit", "static_logit", "pose_norm", "size_norm"):
        g = td2["orm", k].grad
        assert torch.isfinite(g).all(), k  # NaN labels outside windows do not leak
    assert (td2["orm", "pose_norm"].grad[:, 3] == 0).all()  # padded step


def test_slots_reordered_by_first_contact(trajectories):
    td = trajectories(B=1, T=12, N=3)
    c = torch.zeros(1, 12, 3, dtype=torch.bool)
    c[0, 2:, 1] = True  # scene slot 1 touched first
    c[0, 5:, 0] = True
    td["obstacles", "contact"] = c
    order = [1, 0, 2]
    pose_n, size_n = normalize_targets(td["obstacles", "pose"], td["obstacles", "size"])
    static = td["obstacles", "static"][..., order].float()
    td["orm"] = TensorDict(
        {
            "contact_logit": 50.0 * (2 * c[..., order].float() - 1),
            "static_logit": 50.0 * (2 * static - 1),
            "pose_norm": pose_n[..., order, :],
            "size_norm": size_n[..., order, :],
        },
        [1, 12],
    )
    out = ORMLoss()(td)
    for k in ("loss_contact", "loss_static", "loss_pose", "loss_size"):
        assert out[k].item() < 1e-6, k
    wrong = ORMLoss(reorder_slots=False)(td)
    assert wrong["loss_pose"].item() > 1e-2 and wrong["loss_contact"].item() > 1.0


def test_runs_the_model_and_set_keys(tiny_config, trajectories):
    torch.manual_seed(0)
    orm = ORM(tiny_config())
    td = trajectories(B=2, T=10)
    loss = ORMLoss(orm)
    out = loss(td)
    assert ("orm", "pose") not in td.keys(True)  # caller's TensorDict untouched
    assert set(loss.in_keys) >= {"joint_pos", ("obstacles", "contact"), "mask"}
    td2 = td.clone().rename_key_("mask", "valid")
    td2.set(("labels", "contact"), td2.pop(("obstacles", "contact")))
    loss.set_keys(mask="valid", contact=("labels", "contact"))
    assert "valid" in loss.in_keys
    out2 = loss(td2)
    for k in out.keys():
        torch.testing.assert_close(out[k], out2[k])
    with pytest.raises(ValueError, match="not an accepted"):
        loss.set_keys(bogus="x")


def test_bad_input_names_field():
    td = _hand_batch()
    del td["mask"]
    with pytest.raises(ValueError, match="'mask'"):
        ORMLoss()(td)
    td = _hand_batch()
    td["obstacles", "size"] = torch.zeros(1, 4, 2, 3)
    with pytest.raises(ValueError, match="'size'"):
        ORMLoss()(td)


def _three_obstacle_labels(td):
    """``td``'s labels with a third obstacle touched first (t=0..1) and obstacle 0 moved to slot 2."""
    ob = td["obstacles"]
    B, T = td.batch_size
    contact = torch.zeros(B, T, 3, dtype=torch.bool)
    contact[0, 0:2, 0] = True  # the new obstacle: first contact at t=0
    contact[..., 2] = ob["contact"][..., 0]  # the old obstacle 0 (first contact t=1)
    pose = torch.zeros(B, T, 3, 3)
    pose[..., 0, :] = 0.5
    pose[..., 2, :] = ob["pose"][..., 0, :]
    size = torch.full((B, T, 3, 2), 0.4)
    size[..., 2, :] = ob["size"][..., 0, :]
    static = torch.ones(B, T, 3, dtype=torch.bool)
    return contact, static, pose, size


def test_more_labelled_slots_than_the_model_keeps_the_first_touched():
    """N = 2 predicted slots on M = 3 labelled obstacles (N_max = 2 on a Hard scene): the loss is
    the one of the labels reduced to the two obstacles touched first, in that order."""
    td = _hand_batch()
    contact, static, pose, size = _three_obstacle_labels(td)
    wide = td.clone()
    wide["obstacles"] = TensorDict({"contact": contact, "static": static, "pose": pose, "size": size}, td.batch_size)
    narrow = td.clone()
    order = [0, 2]  # first contacts at t=0 and t=1; obstacle 1 is never touched
    narrow["obstacles"] = TensorDict({"contact": contact[..., order], "static": static[..., order],
                                      "pose": pose[..., order, :], "size": size[..., order, :]}, td.batch_size)
    loss = ORMLoss()
    got, want = loss(wide), loss(narrow)
    for key in ("loss_contact", "loss_static", "loss_pose", "loss_size"):
        assert torch.allclose(got[key], want[key]), key


def test_fewer_labelled_slots_than_the_model_is_an_error():
    td = _hand_batch()
    ob = td["obstacles"]
    td["obstacles"] = TensorDict({k: ob[k][..., :1] if k in ("contact", "static") else ob[k][..., :1, :]
                                  for k in ("contact", "static", "pose", "size")}, td.batch_size)
    with pytest.raises(ValueError, match="1 obstacle slots and the model 2"):
        ORMLoss()(td)


def test_iou_term_by_hand():
    # One obstacle, window t = 1..2, a 1 m square at (1, 0). The prediction is the label at t = 1
    # (IoU 1) and the label shifted 0.5 m along x at t = 2 (IoU 0.5 / 1.5 = 1/3); t = 0 lies
    # outside the window. loss_iou = α·((1 − 1) + (1 − 1/3)) / 2 = α/3.
    B, T, N = 1, 3, 1
    contact = torch.tensor([[[False], [True], [True]]])
    pose = torch.full((B, T, N, 3), float("nan"))
    pose[0, 1:, 0] = torch.tensor([1.0, 0.0, 0.0])
    size = torch.full((B, T, N, 2), float("nan"))
    size[0, 1:, 0] = 1.0
    pred_pose = torch.tensor([[[[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], [[1.5, 0.0, 0.0]]]])
    pose_norm, size_norm = normalize_targets(pred_pose, torch.ones(B, T, N, 2))
    td = TensorDict(
        {
            "mask": torch.ones(B, T, dtype=torch.bool),
            "obstacles": {"contact": contact, "static": torch.ones(B, T, N, dtype=torch.bool), "pose": pose, "size": size},
            "orm": {"contact_logit": torch.zeros(B, T, N), "static_logit": torch.zeros(B, T, N),
                    "pose_norm": pose_norm.requires_grad_(), "size_norm": size_norm.requires_grad_()},
        },
        [B, T],
    )
    out = ORMLoss(alpha_iou=3.0)(td)
    assert out["loss_iou"].item() == pytest.approx(1.0, abs=1e-6)
    sum(v for k, v in out.items() if k.startswith("loss_")).backward()
    assert torch.isfinite(pose_norm.grad).all() and pose_norm.grad[0, 0].abs().sum() == 0
    assert "loss_iou" not in ORMLoss()(td).keys()


def test_iou_term_refusals():
    with pytest.raises(ValueError, match="alpha_iou must be >= 0"):
        ORMLoss(alpha_iou=-1.0)


def test_iou_term_on_the_window_equals_the_full_grid():
    # The IoU is computed at the window's steps only; the loss and its gradients are those of the
    # IoU over every (t, slot), masked by the window (the term's definition).
    from probe.orm.box_iou import rotated_box_iou
    from probe.orm.loss import denormalize_targets

    g = torch.Generator().manual_seed(0)
    B, T, N = 2, 40, 3
    contact = torch.zeros(B, T, N, dtype=torch.bool)
    contact[0, 5:20, 0], contact[0, 25:40, 1], contact[1, 0:12, 2] = True, True, True
    pose = torch.where(contact[..., None], torch.rand(B, T, N, 3, generator=g), float("nan"))
    size = torch.where(contact[..., None], 0.3 + 0.5 * torch.rand(B, T, N, 2, generator=g), float("nan"))
    pose_norm = (0.5 * torch.randn(B, T, N, 3, generator=g)).requires_grad_()
    size_norm = (0.5 * torch.randn(B, T, N, 2, generator=g)).requires_grad_()
    mask = torch.ones(B, T, dtype=torch.bool)
    mask[1, 30:] = False
    td = TensorDict({"mask": mask,
                     "obstacles": {"contact": contact, "static": torch.zeros(B, T, N, dtype=torch.bool), "pose": pose,
                                   "size": size},
                     "orm": {"contact_logit": torch.zeros(B, T, N), "static_logit": torch.zeros(B, T, N),
                             "pose_norm": pose_norm, "size_norm": size_norm}}, [B, T])
    loss_fn = ORMLoss(alpha_iou=2.0)
    got = loss_fn(td)["loss_iou"]
    got.backward()
    grads = pose_norm.grad.clone(), size_norm.grad.clone()
    pose_norm.grad, size_norm.grad = None, None
    # The reference: the IoU on the whole grid, labels zeroed outside the window, masked sum.
    win = contact & mask[..., None]
    pp, ps = denormalize_targets(pose_norm, size_norm, loss_fn.config, wrap=False)
    iou = rotated_box_iou(torch.cat([pp, ps], -1),
                          torch.cat([torch.where(win[..., None], pose, 0.0), torch.where(win[..., None], size, 0.0)], -1))
    per_slot = torch.where(win, 1.0 - iou, 0.0).sum(1) / win.sum(1).clamp_min(1)
    want = 2.0 * per_slot.sum(-1).mean()
    want.backward()
    assert got.item() == pytest.approx(want.item(), rel=1e-6)
    assert torch.allclose(grads[0], pose_norm.grad, atol=1e-7) and torch.allclose(grads[1], size_norm.grad, atol=1e-7)
    assert grads[0][1, 30:].abs().sum() == 0  # padding gets no gradient
