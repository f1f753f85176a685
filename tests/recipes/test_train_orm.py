import dataclasses
import json
import os
import warnings

import pytest
import torch
from tensordict import TensorDict

from probe.orm import (DEFAULT_OUT_KEYS, ORM, ORMCheckpointError, ORMConfig, ORMLoss, ORMNet, load_orm_checkpoint,
                       normalize_targets, save_orm_checkpoint)
from probe.orm.reconstructor import DeploySettings
from probe.data import TrajectoryDataset
from probe.data.curation import CONTACT_MODES
import probe.orm.training as train_orm
from probe.eval.validation import validate
from probe.orm.training import Config, make_lr_scheduler, mode_weights, train_transform, warn_slow_autocast
from recipes.train_orm import main

FIXTURE = os.path.join(os.path.dirname(__file__), "..", "data", "fixtures", "tiny")
TINY = ORMConfig(input_set="D", d_model=16, n_layers=1, n_heads=2, d_ff=32, decoder_hidden=16, n_slots=3)
# Mirror-averaged and filtered with a half-life of 5 steps (0.2 s at 25 Hz).
SMOOTHED = DeploySettings(mirror_average=True, smooth_half_life_s=0.2)


def test_trains_checkpoints_and_resumes(tmp_path):
    out = str(tmp_path / "orm")
    cfg = Config(output_dir=out, dataset_dir=FIXTURE, selection="all", val_fraction=0.3, orm=TINY, epochs=1,
                 batch_size=2, steps_per_epoch=2, val_batches=1, torch_threads=1, ship_dir=str(tmp_path / "ship"))
    main(cfg)
    metrics = json.load(open(os.path.join(out, "metrics.json")))
    assert metrics["epochs"] == 1 and "loss" in metrics["validation"]
    from probe.orm import read_orm_checkpoint
    from probe.orm.reconstructor import deploy_settings_of

    # Every orm.pt carries the settings it was validated under; the shipped one also in its manifest.
    assert deploy_settings_of(os.path.join(out, "orm.pt"),
                              read_orm_checkpoint(os.path.join(out, "orm.pt"))["extra"]) == cfg.deploy
    assert json.load(open(tmp_path / "ship" / "manifest.json"))["deploy"] == cfg.deploy.to_dict()
    orm = load_orm_checkpoint(os.path.join(out, "orm.pt"), TINY)
    assert orm.config.d_model == 16
    manifest = json.load(open(tmp_path / "ship" / "manifest.json"))
    for key in ("dataset_manifest_sha256", "git_commit", "seed", "epochs", "wall_s", "validation", "config"):
        assert key in manifest
    before = torch.load(os.path.join(out, "checkpoint.pt"), weights_only=False)
    cfg.resume, cfg.epochs = True, 2
    main(cfg)
    after = torch.load(os.path.join(out, "checkpoint.pt"), weights_only=False)
    assert before["meta"]["epoch"] == 1 and after["meta"]["epoch"] == 2
    assert after["meta"]["step"] == before["meta"]["step"] + 2


def test_two_dataset_dirs_train_as_one(tmp_path):
    # The fixture twice: twice the trajectories, in one split, with length-grouped, mirrored batches.
    out = str(tmp_path / "orm")
    cfg = Config(output_dir=out, dataset_dir=[FIXTURE, FIXTURE], selection="all", val_fraction=0.3, orm=TINY,
                 epochs=1, batch_size=2, steps_per_epoch=0, torch_threads=1, length_grouping=2, mirror_prob=0.5, shift_x=0.3)
    main(cfg)
    meta = torch.load(os.path.join(out, "checkpoint.pt"), weights_only=False)["meta"]
    n = len(TrajectoryDataset(FIXTURE))
    assert meta["n_train"] + meta["n_val"] == 2 * n
    assert meta["step"] == meta["n_train"] // 2  # steps_per_epoch=0: one pass over the training split
    assert meta["dataset_dir"] == [FIXTURE, FIXTURE] and len(meta["dataset_manifest_sha256"]) == 16
    with pytest.raises(ValueError, match="dataset_dir: name at least one"):
        main(Config(output_dir=str(tmp_path / "x"), dataset_dir=[], orm=TINY))


def test_train_transform_composes_mirror_then_shift():
    assert train_transform(Config()) is None
    both = train_transform(Config(mirror_prob=1.0, shift_x=0.4))
    assert [type(t).__name__ for t in both] == ["MirrorCorridor", "ShiftCorridor"]
    assert both[1].max_shift == 0.4
    ds = TrajectoryDataset(FIXTURE)
    torch.manual_seed(1)
    plain = ds.replay_buffer(batch_size=4).sample()
    torch.manual_seed(1)
    moved = ds.replay_buffer(batch_size=4, transform=train_transform(Config(shift_x=0.4))).sample()
    dx = moved["pose"][..., 0] - plain["pose"][..., 0]  # (B, T): one shift per trajectory
    assert torch.allclose(dx, dx[:, :1].expand_as(dx), atol=1e-6) and float(dx.abs().max()) <= 0.4
    assert torch.allclose(moved["obstacles", "pose"][..., 0] - plain["obstacles", "pose"][..., 0],
                          dx[..., None].expand(-1, -1, moved["obstacles", "pose"].shape[-2]), atol=1e-6)


def test_whole_split_validation_weights_every_trajectory_alike():
    # val_batches=0 validates on ds.batches(): the loss of the whole split is the mean of the
    # trajectories' own losses, however the batches fall, and two passes agree exactly.
    ds = TrajectoryDataset(FIXTURE)
    torch.manual_seed(0)
    orm = ORM(TINY)
    loss_fn = ORMLoss(orm)
    whole = validate(orm, loss_fn, ds.batches(3), 10_000)
    singles = [validate(orm, loss_fn, [b], 10_000)["loss"] for b in ds.batches(1)]
    assert len(singles) == len(ds) > 3
    assert whole["loss"] == pytest.approx(sum(singles) / len(singles), rel=1e-5)
    again = validate(orm, loss_fn, ds.batches(3), 10_000)
    assert all(again[k] == whole[k] for k in ("loss_contact", "loss_static", "loss_pose", "loss_size", "n_obstacles"))


class _BoxStub(ORMNet):
    """Stand-in ORM network: every slot at every step is the box (x, y, yaw, 0.4, 1.0), either
    fixed (``pose``) or 1.2 m ahead of the robot along x, at its y and yaw (``pose=None``, which
    commutes with the reflection); contact and static logits 0."""

    def __init__(self, pose=None, n_slots=3):
        super().__init__(ORMConfig(d_model=16, n_layers=1, n_heads=2, d_ff=32, decoder_hidden=16, n_slots=n_slots))
        self.fixed, self.n_slots = pose, n_slots

    def forward(self, *channels):
        robot = channels[self.config.channels.index("pose")]  # (B, T, 3)
        b, t = robot.shape[:2]
        if self.fixed is None:
            pose = robot + torch.tensor([1.2, 0.0, 0.0])
        else:
            pose = torch.tensor(self.fixed).expand(b, t, 3)
        pose = pose[:, :, None].expand(b, t, self.n_slots, 3)
        size = torch.tensor([0.4, 1.0]).expand(b, t, self.n_slots, 2)
        pose_n, size_n = normalize_targets(pose, size, self.config)
        zeros = torch.zeros(b, t, self.n_slots)
        return zeros, zeros, pose, size, pose_n, size_n


def test_mirrored_validation_averages_each_answer_with_its_reflection():
    ds = TrajectoryDataset(FIXTURE)
    batches = list(ds.batches(3))
    for b in batches:  # the fixture's robot touches nothing: give obstacle 0 a contact window
        b["obstacles", "contact"][:, 5:20, 0] = 1
    loss_fn = ORMLoss(ORM(TINY))
    # A fixed answer (1.2, 0.3, 0.2) and its reflection (1.2, -0.3, -0.2) average to (1.2, 0, 0).
    off_centre = validate(_BoxStub((1.2, 0.3, 0.2)), loss_fn, batches, 10_000)
    centred = validate(_BoxStub((1.2, 0.0, 0.0)), loss_fn, batches, 10_000)
    # Scored as Table I scores: only boxes present in the scene count.
    assert off_centre["n_obstacles"] == sum(int(b["obstacles", "present"][:, 0, 0].sum()) for b in batches) > 0
    assert off_centre["iou_final"] != pytest.approx(centred["iou_final"])
    assert off_centre["iou_final_mirrored"] == pytest.approx(centred["iou_final"], abs=1e-6)
    assert centred["iou_final_mirrored"] == pytest.approx(centred["iou_final"], abs=1e-6)
    # An answer that reflects with the input is its own mirror average.
    equivariant = validate(_BoxStub(None), loss_fn, batches, 10_000)
    assert equivariant["iou_final"] > 0.05
    assert equivariant["iou_final_mirrored"] == pytest.approx(equivariant["iou_final"], abs=1e-6)
    # iou_final_smoothed filters the mirror-averaged boxes over time: a fixed answer stays, one that
    # follows the robot lags behind it; no filter is the mirror average itself.
    assert validate(_BoxStub((1.2, 0.3, 0.2)), loss_fn, batches, 10_000, deploy=SMOOTHED)[
        "iou_final_smoothed"] == pytest.approx(off_centre["iou_final_mirrored"], abs=1e-6)
    assert equivariant["iou_final_smoothed"] == pytest.approx(equivariant["iou_final_mirrored"], abs=1e-6)
    lagged = validate(_BoxStub(None), loss_fn, batches, 10_000, deploy=SMOOTHED)
    assert lagged["iou_final_smoothed"] != pytest.approx(equivariant["iou_final_mirrored"], abs=1e-4)


def test_validation_by_table_row_averages_the_rows_obstacles():
    from probe.eval.tables import TABLE_ROWS, scene_row_labels

    ds = TrajectoryDataset(FIXTURE)
    batches = list(ds.batches(3))
    for b in batches:  # the first box present in each scene gets a contact window
        first = b["obstacles", "present"][:, 0].int().argmax(-1)
        b["obstacles", "contact"][torch.arange(b.shape[0]), 5:20, first] = 1
    loss_fn, stub = ORMLoss(ORM(TINY)), _BoxStub(None)
    whole = validate(stub, loss_fn, batches, 10_000, deploy=SMOOTHED)
    # By hand: each trajectory alone gives its one obstacle's IoU, and scene_row_labels its row.
    by_row = {}
    for b in batches:
        for i in range(b.shape[0]):
            one = b[i:i + 1]
            first = int(one["obstacles", "present"][0, 0].int().argmax())
            row = scene_row_labels(one["obstacles", "present"][:, 0], one["obstacles", "static"][:, 0],
                                   one["obstacles", "pose"][:, 0, :, 0])[0, first]
            by_row.setdefault(row, []).append(validate(stub, loss_fn, [one], 10_000, deploy=SMOOTHED)["iou_final_smoothed"])
    assert by_row and "" not in by_row
    for category, kind in TABLE_ROWS:
        got = whole[f"iou_smoothed_{category}_{kind}".lower().replace(" ", "_")]
        want = by_row.get(f"{category} {kind}")
        if want is None:
            assert got != got  # NaN: no obstacle of that row
        else:
            assert got == pytest.approx(sum(want) / len(want), abs=1e-6)


def test_stops_after_the_epoch_that_passes_max_wall_minutes(tmp_path):
    out = str(tmp_path / "orm")
    # A limit of ~0 s: the first epoch ends past it, so 1 of 3 epochs runs.
    cfg = Config(output_dir=out, dataset_dir=FIXTURE, selection="all", val_fraction=0.3, orm=TINY, epochs=3,
                 batch_size=2, steps_per_epoch=1, val_batches=1, torch_threads=1, max_wall_minutes=1e-9)
    main(cfg)
    metrics = json.load(open(os.path.join(out, "metrics.json")))
    assert metrics["epochs"] == 1 and metrics["epochs_configured"] == 3
    assert torch.load(os.path.join(out, "checkpoint.pt"), weights_only=False)["meta"]["epoch"] == 1


def test_mode_weights():
    modes = torch.tensor([CONTACT_MODES.index("direct_static"), CONTACT_MODES.index("none"),
                          CONTACT_MODES.index("direct_static")])
    assert mode_weights(modes, {}) is None
    assert mode_weights(modes, {"direct_static": 3.0}).tolist() == [3.0, 1.0, 3.0]
    with pytest.raises(ValueError, match="mode_oversampling.*'sideways'"):
        mode_weights(modes, {"sideways": 2.0})
    with pytest.raises(ValueError, match="mode_oversampling.*>= 0"):
        mode_weights(modes, {"none": -1.0})


def test_resume_past_max_wall_minutes_trains_no_further_and_ships(tmp_path):
    out = str(tmp_path / "orm")
    cfg = Config(output_dir=out, dataset_dir=FIXTURE, selection="all", val_fraction=0.3, orm=TINY, epochs=3,
                 batch_size=2, steps_per_epoch=1, val_batches=1, torch_threads=1, max_wall_minutes=1e-9)
    main(cfg)  # stops after epoch 1 of 3
    cfg.resume, cfg.ship_dir = True, str(tmp_path / "ship")
    main(cfg)
    ck = torch.load(os.path.join(out, "checkpoint.pt"), weights_only=False)
    assert ck["meta"]["epoch"] == 1 and ck["meta"]["step"] == 1
    manifest = json.load(open(tmp_path / "ship" / "manifest.json"))
    assert manifest["epochs"] == 1 and manifest["validation"]["loss"] == ck["meta"]["validation"]["loss"]


def test_cosine_schedule_hand_values():
    # lr 1e-3 → 1e-4 over 12 steps after 2 warm-up steps: 5e-4, 1e-3 (warm-up), then
    # 1e-4 + 9e-4·(1 + cos(π·k/10))/2 for k = 1.., reaching 1e-4 at step 12 and staying there.
    cfg = Config(lr=1e-3, lr_schedule="cosine", lr_min=1e-4, lr_warmup_steps=2)
    optim = torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=cfg.lr)
    sched = make_lr_scheduler(optim, cfg, total_steps=12)
    lrs = []
    for _ in range(14):
        lrs.append(optim.param_groups[0]["lr"])
        optim.step()
        sched.step()
    assert lrs[0] == pytest.approx(5e-4) and lrs[1] == pytest.approx(1e-3) and lrs[2] == pytest.approx(1e-3)
    assert lrs[7] == pytest.approx(1e-4 + 9e-4 * 0.5)  # half way: k = 5 of 10
    assert lrs[12] == pytest.approx(1e-4) and lrs[13] == pytest.approx(1e-4)
    with pytest.raises(ValueError, match="lr_schedule"):
        make_lr_scheduler(optim, Config(lr_schedule="step"), total_steps=12)


def test_init_from_starts_from_the_checkpoint_weights(tmp_path):
    first = str(tmp_path / "a")
    base = dict(dataset_dir=FIXTURE, selection="all", val_fraction=0.3, orm=TINY, epochs=1, batch_size=2,
                steps_per_epoch=1, val_batches=0, torch_threads=1)
    main(Config(output_dir=first, **base))
    assert "validation_init" not in torch.load(os.path.join(first, "checkpoint.pt"), weights_only=False)["meta"]
    # lr 0: the fine-tuned weights are exactly those it started from.
    main(Config(output_dir=str(tmp_path / "b"), init_from=os.path.join(first, "orm.pt"), lr=0.0, lr_min=0.0, **base))
    a = load_orm_checkpoint(os.path.join(first, "orm.pt")).state_dict()
    b = load_orm_checkpoint(str(tmp_path / "b" / "orm.pt")).state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    meta = torch.load(str(tmp_path / "b" / "checkpoint.pt"), weights_only=False)["meta"]
    assert len(meta["init_from_sha256"]) == 16
    # The starting weights are validated on the run's split before training: with lr 0 and the
    # whole split validated in order, that is exactly the epoch's own validation.
    init, final = meta["validation_init"], meta["validation"]
    assert all(init[k] == final[k] for k in ("loss_contact", "loss_static", "loss_pose", "loss_size", "n_obstacles"))


@pytest.mark.parametrize("grow,flag,field", [
    (dict(n_layers=TINY.n_layers + 1), "init_deepen", "'n_layers'"),
])
def test_init_deepen_starts_a_larger_model_from_the_checkpoint(tmp_path, grow, flag, field):
    first = str(tmp_path / "a")
    base = dict(dataset_dir=FIXTURE, selection="all", val_fraction=0.3, epochs=1, batch_size=2, steps_per_epoch=1,
                val_batches=0, torch_threads=1)
    main(Config(output_dir=first, orm=TINY, **base))
    larger = dataclasses.replace(TINY, **grow)
    with pytest.raises(ORMCheckpointError, match=field):  # a larger config needs the flag
        main(Config(output_dir=str(tmp_path / "b"), init_from=os.path.join(first, "orm.pt"), orm=larger, **base))
    main(Config(output_dir=str(tmp_path / "b"), init_from=os.path.join(first, "orm.pt"), orm=larger,
                **{flag: True}, **base))
    # The larger model starts as the checkpoint's function: its validation before training is the
    # checkpoint's own (the first run's last validation, on the same split).
    smaller = torch.load(os.path.join(first, "checkpoint.pt"), weights_only=False)["meta"]["validation"]
    init = torch.load(str(tmp_path / "b" / "checkpoint.pt"), weights_only=False)["meta"]["validation_init"]
    metrics = ("loss_contact", "loss_static", "loss_pose", "loss_size", "loss", "iou_final", "n_obstacles")
    assert [init[k] for k in metrics] == pytest.approx([smaller[k] for k in metrics], rel=1e-5, nan_ok=True)
    assert load_orm_checkpoint(str(tmp_path / "b" / "orm.pt")).config == larger


def test_bfloat16_autocast_on_a_cpu_without_it_warns(monkeypatch):
    bf16 = Config(orm=ORMConfig.cpu(autocast_dtype="bfloat16"))
    monkeypatch.setattr(train_orm, "native_bf16_ok", lambda: False)
    with pytest.warns(RuntimeWarning, match="orm.autocast_dtype: bfloat16"):
        warn_slow_autocast(bf16)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warn_slow_autocast(Config(orm=ORMConfig.cpu(autocast_dtype=None)))  # float32: nothing to say
        monkeypatch.setattr(train_orm, "native_bf16_ok", lambda: True)
        warn_slow_autocast(bf16)


def test_a_run_killed_mid_epoch_resumes_to_the_uninterrupted_weights(tmp_path, monkeypatch):
    def run(out, **kw):
        cfg = Config(output_dir=str(out), dataset_dir=FIXTURE, selection="all", val_fraction=0.3, orm=TINY,
                     epochs=2, batch_size=2, steps_per_epoch=4, val_batches=1, torch_threads=1, length_grouping=4,
                     mirror_prob=0.5, checkpoint_every_steps=2, lr_schedule="cosine", lr_warmup_steps=1, **kw)
        main(cfg)
        return cfg

    run(tmp_path / "whole")
    # Kill the second run in its 7th training step: epoch 2, after the checkpoint at step 6.
    calls = {"n": 0}
    real_step = torch.optim.Adam.step

    def dying_step(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 7:
            raise KeyboardInterrupt
        return real_step(self, *a, **k)

    monkeypatch.setattr(torch.optim.Adam, "step", dying_step)
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path / "killed")
    monkeypatch.setattr(torch.optim.Adam, "step", real_step)
    mid = torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)["meta"]
    assert (mid["epoch"], mid["step_in_epoch"], mid["step"]) == (1, 2, 6)
    run(tmp_path / "killed", resume=True)
    whole = torch.load(tmp_path / "whole" / "checkpoint.pt", weights_only=False)
    resumed = torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)
    assert (resumed["meta"]["epoch"], resumed["meta"]["step"]) == (2, 8)
    assert "step_in_epoch" not in resumed["meta"]
    for name, value in whole["state"]["orm"].items():
        assert torch.equal(value, resumed["state"]["orm"][name]), name
    assert resumed["meta"]["validation"]["loss"] == whole["meta"]["validation"]["loss"]


def test_checkpoint_every_steps_must_not_be_negative(tmp_path):
    cfg = Config(output_dir=str(tmp_path), dataset_dir=FIXTURE, selection="all", val_fraction=0.3, orm=TINY,
                 checkpoint_every_steps=-1, torch_threads=1)
    with pytest.raises(ValueError, match="checkpoint_every_steps"):
        main(cfg)


def _more_frames(data):  # a regeneration that came out different
    manifest = json.load(open(data / "manifest.json"))
    manifest["totals"]["frames"] += 1
    json.dump(manifest, open(data / "manifest.json", "w"))


def _one_episode_less(data):  # re-curated with other targets
    curation = json.load(open(data / "curation.json"))
    curation["episodes"] = curation["episodes"][:-1]
    json.dump(curation, open(data / "curation.json", "w"))


@pytest.mark.parametrize("selection, change, message", [("all", _more_frames, "manifest hash"),
                                                        ("curated", _one_episode_less, "another selection")])
def test_resume_on_other_data_is_refused(tmp_path, selection, change, message):
    import shutil
    from probe.checkpoint import CheckpointError

    data = tmp_path / "data"
    shutil.copytree(FIXTURE, data)
    cfg = Config(output_dir=str(tmp_path / "orm"), dataset_dir=str(data), selection=selection, val_fraction=0.3,
                 orm=TINY, epochs=1, batch_size=2, steps_per_epoch=1, val_batches=1, torch_threads=1)
    main(cfg)
    change(data)
    cfg.resume, cfg.epochs = True, 2
    with pytest.raises(CheckpointError, match=message):
        main(cfg)


def test_validation_scores_the_deployed_estimator_as_a_detector():
    ds = TrajectoryDataset(FIXTURE)
    batches = list(ds.batches(3))
    for b in batches:  # the first box present in each scene gets a contact window from step 5
        first = b["obstacles", "present"][:, 0].int().argmax(-1)
        b["obstacles", "contact"][torch.arange(b.shape[0]), 5:20, first] = 1
    loss_fn, stub = ORMLoss(ORM(TINY)), _BoxStub(None)
    # The stub's contact logits are 0: P = 0.5, on at threshold 0.5 in every slot at every step. So the one
    # obstacle of a scene is detected at its first contact (latency 0), slot 0 was on before it (1 false
    # detection) and slots 1 and 2 have no obstacle and are on (2 more): 3 per scene.
    on = validate(stub, loss_fn, batches, 10_000, deploy=SMOOTHED)
    assert on["recall_min"] == 1.0 and on["false_per_scene_max"] == 3.0
    rows = [k for k in on if k.startswith("recall_") and k != "recall_min"]
    assert rows and all(on[k] == 1.0 for k in rows)
    # At 0.6 no slot is ever on: nothing detected, nothing claimed.
    off = validate(stub, loss_fn, batches, 10_000, deploy=dataclasses.replace(SMOOTHED, contact_threshold=0.6))
    assert off["recall_min"] == 0.0 and off["false_per_scene_max"] == 0.0


def _tiny_run(out, **kw):
    cfg = Config(output_dir=str(out), dataset_dir=FIXTURE, selection="all", val_fraction=0.3, orm=TINY, epochs=1,
                 batch_size=2, steps_per_epoch=2, val_batches=1, torch_threads=1, mirror_prob=0.5, **kw)
    main(cfg)
    return cfg


def test_device_cpu_trains_the_weights_of_a_config_without_the_key(tmp_path, checkpoint_tensors):
    from probe.config import load_config

    plain, cpu = tmp_path / "plain.yaml", tmp_path / "cpu.yaml"
    plain.write_text("epochs: 1\n")
    cpu.write_text("epochs: 1\ndevice: cpu\n")
    assert load_config(Config, plain) == load_config(Config, cpu) and Config().device == "cpu"
    _tiny_run(tmp_path / "a")
    _tiny_run(tmp_path / "b", device="cpu")
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=False)
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=False)
    ta, tb = dict(checkpoint_tensors(a["state"])), dict(checkpoint_tensors(b["state"]))
    assert ta.keys() == tb.keys() and "cuda" not in a["state"]  # no CUDA generator state on the CPU
    for k in ta:
        assert ta[k].device.type == "cpu" and torch.equal(ta[k], tb[k]), k
    assert a["meta"]["validation"]["loss"] == b["meta"]["validation"]["loss"]


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_a_gpu_run_saves_cpu_tensors_and_resumes_on_the_cpu(tmp_path, checkpoint_tensors):
    cfg = _tiny_run(tmp_path / "run", device="cuda")
    ck = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)  # no map_location: as saved
    assert "cuda" in ck["state"]  # the CUDA generator, for a resume on the GPU
    bad = [k for k, t in checkpoint_tensors(ck["state"]) if t.device.type != "cpu"]
    assert not bad, bad
    assert all(t.device.type == "cpu" for _, t in checkpoint_tensors(torch.load(tmp_path / "run" / "orm.pt", weights_only=False)))
    cfg.device, cfg.resume, cfg.epochs = "cpu", True, 2
    main(cfg)
    after = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    assert (after["meta"]["epoch"], after["meta"]["step"]) == (2, 4)
