"""ORM checkpoints: round trip, atomic write, clear errors on mismatch."""
import pytest
import torch
from tensordict import TensorDict

from probe.orm import ORM, ORMCheckpointError, load_orm_checkpoint, read_orm_checkpoint, save_orm_checkpoint


@pytest.fixture
def saved(tiny_config, tmp_path):
    torch.manual_seed(0)
    orm = ORM(tiny_config(input_set="C"), in_keys={"joint_torque": ("obs", "tau")})
    path = save_orm_checkpoint(tmp_path / "ckpt" / "orm.pt", orm, extra={"epoch": 7})
    return orm, path


def test_round_trip(saved, tiny_config):
    orm, path = saved
    assert [p.name for p in path.parent.iterdir()] == ["orm.pt"]  # no temporary left behind
    loaded = load_orm_checkpoint(path, tiny_config(input_set="C", dropout=0.1))  # runtime fields may differ
    assert loaded.in_keys == orm.in_keys and loaded.config.dropout == 0.1
    td = TensorDict({"joint_pos": torch.randn(2, 6, 12), "joint_vel": torch.randn(2, 6, 12),
                     "obs": {"tau": torch.randn(2, 6, 12)}}, [2, 6])
    with torch.no_grad():
        a, b = orm.eval()(td.clone()), loaded.eval()(td.clone())
    for key in orm.out_keys:
        assert torch.equal(a[key], b[key])
    assert read_orm_checkpoint(path)["extra"] == {"epoch": 7}
    assert load_orm_checkpoint(path).config == orm.config  # no config: the file's


def test_overwrite_is_atomic(saved, monkeypatch):
    orm, path = saved
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(OSError, match="disk full"):
        save_orm_checkpoint(path, orm)
    assert path.read_bytes() == before
    assert [p.name for p in path.parent.iterdir()] == ["orm.pt"]


@pytest.mark.parametrize(
    "overrides,field",
    [(dict(input_set="D"), "input_set"), (dict(d_model=64), "d_model"), (dict(n_layers=3), "n_layers"),
     (dict(context=32), "context"), (dict(joint_vel_scale=0.1), "joint_vel_scale")],
)
def test_mismatch_names_file_and_field(saved, tiny_config, overrides, field):
    _, path = saved
    with pytest.raises(ORMCheckpointError) as err:
        load_orm_checkpoint(path, tiny_config(**{"input_set": "C", **overrides}))
    msg = str(err.value)
    assert str(path) in msg and repr(field) in msg
    assert isinstance(err.value, ValueError)


def test_deepen_appends_identity_blocks(saved, tiny_config):
    orm, path = saved
    deep = load_orm_checkpoint(path, tiny_config(input_set="C", n_layers=4), deepen=True)
    assert len(deep.module.blocks) == 4
    new = deep.module.blocks[2]
    assert torch.count_nonzero(new.proj.weight) == 0 and torch.count_nonzero(new.fc2.bias) == 0
    assert torch.count_nonzero(new.qkv.weight) > 0  # the rest keeps its fresh initialisation
    td = TensorDict({"joint_pos": torch.randn(2, 20, 12), "joint_vel": torch.randn(2, 20, 12),
                     "obs": {"tau": torch.randn(2, 20, 12)}}, [2, 20])  # T > context: banded mask too
    with torch.no_grad():
        a, b = orm.eval()(td.clone()), deep.eval()(td.clone())
    for key in orm.out_keys:
        assert torch.equal(a[key], b[key])
    # It trains: the zeroed projections get gradients at once.
    deep.train()
    out = deep(td.clone())
    out["orm", "pose"].square().sum().backward()
    assert new.proj.weight.grad.abs().sum() > 0 and new.fc2.weight.grad.abs().sum() > 0


def test_deepen_only_adds_blocks(saved, tiny_config):
    _, path = saved
    with pytest.raises(ORMCheckpointError, match="'n_layers' = 2 exceeds the config's 1"):
        load_orm_checkpoint(path, tiny_config(input_set="C", n_layers=1), deepen=True)
    with pytest.raises(ORMCheckpointError, match="'d_model'"):
        load_orm_checkpoint(path, tiny_config(input_set="C", n_layers=3, d_model=64), deepen=True)


def test_not_a_checkpoint(tmp_path):
    bad = tmp_path / "x.pt"
    torch.save({"weights": torch.zeros(2)}, bad)
    with pytest.raises(ORMCheckpointError, match="not an ORM checkpoint"):
        load_orm_checkpoint(bad)
    with pytest.raises(ORMCheckpointError, match="no such"):
        load_orm_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"junk")
    with pytest.raises(ORMCheckpointError, match="junk.pt"):
        load_orm_checkpoint(tmp_path / "junk.pt")


def test_split_hypotheses_starts_as_the_single_box(saved, tiny_config):
    orm, path = saved
    split = load_orm_checkpoint(path, tiny_config(input_set="C", n_hypotheses=3), split_hypotheses=True,
                                hypothesis_spread=0.25)
    assert split.out_keys[-2:] == [("orm", "box_hypotheses"), ("orm", "hypothesis_logit")]
    td = TensorDict({"joint_pos": torch.randn(2, 6, 12), "joint_vel": torch.randn(2, 6, 12),
                     "obs": {"tau": torch.randn(2, 6, 12)}}, [2, 6])
    with torch.no_grad():
        a, b = orm.eval()(td.clone()), split.eval()(td.clone())
    for key in orm.out_keys:  # the first, unshifted box is chosen: the same estimate
        assert torch.equal(a[key], b[key])
    boxes = b["orm", "box_hypotheses"]
    want = torch.cat([a["orm", "pose_norm"], a["orm", "size_norm"]], -1)
    for k, dy in enumerate((0.0, 0.25, -0.25)):  # shifted across the corridor, nothing else
        assert torch.allclose(boxes[..., k, :], want + torch.tensor([0.0, dy, 0.0, 0.0, 0.0]), atol=1e-6)
    assert torch.equal(b["orm", "hypothesis_logit"], torch.zeros(2, 6, 3, 3))
    with pytest.raises(ValueError, match="needs the target config"):
        load_orm_checkpoint(path, split_hypotheses=True)


def test_split_hypotheses_needs_a_single_hypothesis_file(tiny_config, tmp_path):
    path = save_orm_checkpoint(tmp_path / "orm.pt", ORM(tiny_config(input_set="C", n_hypotheses=2)))
    with pytest.raises(ORMCheckpointError, match="'n_hypotheses' = 2") as err:
        load_orm_checkpoint(path, tiny_config(input_set="C", n_hypotheses=3), split_hypotheses=True)
    assert str(path) in str(err.value)


@pytest.fixture
def saved_trained(tiny_config, tmp_path):
    """A tiny net with weights far from their initialisation (N(0, 0.3)), as after training."""
    torch.manual_seed(1)
    orm = ORM(tiny_config(input_set="C"))
    with torch.no_grad():
        for p in orm.module.parameters():
            p.normal_(0.0, 0.3)
    return orm, save_orm_checkpoint(tmp_path / "trained.pt", orm)


def _inputs(T=20, seed=2):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({k: torch.randn(2, T, 12, generator=g) for k in ("joint_pos", "joint_vel", "joint_torque")}, [2, T])


@pytest.mark.parametrize("m,d_ff,hidden", [(2, 64, 32), (2, 96, 32), (3, 80, 48)])
def test_widen_computes_the_same_function(saved_trained, tiny_config, m, d_ff, hidden):
    orm, path = saved_trained
    wide = load_orm_checkpoint(path, tiny_config(input_set="C", d_model=32 * m, d_ff=d_ff, decoder_hidden=hidden),
                               widen=True, widen_noise=0.05)
    td = _inputs()  # T = 20 > context 16: the banded mask too
    with torch.no_grad():
        a, b = orm.eval()(td.clone()), wide.eval()(td.clone())
    for key in orm.out_keys:
        assert torch.allclose(a[key], b[key], atol=1e-5), key
    old, new = orm.module.blocks[0], wide.module.blocks[0]
    assert torch.equal(new.ln1.weight, old.ln1.weight.repeat(m))  # the residual stream is repeated
    assert torch.equal(new.proj.bias, old.proj.bias.repeat(m))
    # Head 0's rotary pair 1 (dims 2, 3) moves to pair m (dims 2m, 2m+1), scaled by √m; the
    # perturbed copies of its input columns sum back to the old column.
    q_old, q_new = old.qkv.weight[:32], new.qkv.weight[:32 * m]
    assert torch.allclose(q_new[2 * m].view(m, 32).sum(0), q_old[2] * m ** 0.5, atol=1e-6)
    assert torch.count_nonzero(q_new[2]) == 0  # new q rows: zero
    # New value dims (head 0's dims 16 .. 16m) reach the residual through zero columns of proj.
    assert torch.count_nonzero(new.proj.weight[:, 16:16 * m]) == 0
    if d_ff > 64:  # new feed-forward units: random inputs, zero outputs
        assert torch.count_nonzero(new.fc2.weight[:, 64:]) == 0 and torch.count_nonzero(new.fc1.weight[64:]) > 0
    assert torch.count_nonzero(wide.module.decoder[2].weight[:, 32:]) == 0  # so have new decoder units


def test_widened_copies_part_under_training(saved_trained, tiny_config):
    _, path = saved_trained
    wide = load_orm_checkpoint(path, tiny_config(input_set="C", d_model=64, d_ff=96), widen=True, widen_noise=0.05)
    wide(_inputs())["orm", "pose"].square().sum().backward()
    g = wide.module.embed.weight.grad
    assert not torch.allclose(g[:32], g[32:])  # the two copies of the stream get different gradients
    blk = wide.module.blocks[0]
    assert blk.fc2.weight.grad[:, 64:].abs().sum() > 0  # new units learn at once
    assert blk.proj.weight.grad[:, 16:32].abs().sum() > 0  # so do the new value dims
    assert blk.qkv.weight.grad[2].abs().sum() > 0  # and the new (zero) q rows


@pytest.mark.parametrize("overrides,field", [(dict(d_model=48), "d_model 32 → 48"), (dict(d_model=64, n_heads=4), "n_heads 2 → 4"),
                                             (dict(d_model=64, d_ff=32), "d_ff 64 → 32"),
                                             (dict(d_model=64, decoder_hidden=16), "decoder_hidden 32 → 16"), (dict(d_model=64, n_slots=2), "'n_slots'")])
def test_widen_refuses_what_it_cannot_preserve(saved, tiny_config, overrides, field):
    _, path = saved
    with pytest.raises(ORMCheckpointError, match=field) as err:
        load_orm_checkpoint(path, tiny_config(input_set="C", **overrides), widen=True)
    assert str(path) in str(err.value)
    with pytest.raises(ValueError, match="needs the target config"):
        load_orm_checkpoint(path, widen=True)
