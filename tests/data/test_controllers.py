"""Controller contract, registry and per-scene mixture."""
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from probe.data import controllers
from probe.data.controllers import (ControllerMixture, PolicyConfig, make_controller, register_controller,
                                    registered_controllers)


class _Env:
    action_scale = 0.25


def _const(v, keys=("command", "action")):
    dims = {"command": 3, "action": 12, ("nav", "memory"): 2}
    return TensorDictModule(lambda pose: tuple(torch.full((pose.shape[0], dims[k]), float(v)) for k in keys),
                            in_keys=["pose"], out_keys=list(keys))


def test_scripted_is_registered_and_builds():
    assert "scripted" in registered_controllers()
    ctrl = make_controller(PolicyConfig(params={"speed": [0.3, 0.35]}), _Env())
    assert {"command", "action"} <= set(ctrl.out_keys)
    assert ctrl.module[0].params.speed == (0.3, 0.35)


def test_import_path_factories_resolve():
    ctrl = make_controller(PolicyConfig(id="x", controller="probe.data.controllers:_scripted"), _Env())
    assert "action" in ctrl.out_keys


def test_errors_name_the_policy():
    with pytest.raises(ValueError, match=r"policies\[p1\]\.controller: unknown controller 'nope'.*scripted"):
        make_controller(PolicyConfig(id="p1", controller="nope"), _Env())
    with pytest.raises(ValueError, match=r"policies\[p2\]: bad params.*unknown ScriptedNavParams field"):
        make_controller(PolicyConfig(id="p2", params={"sped": 1}), _Env())
    with pytest.raises(ValueError, match=r"policies\[p3\].*no checkpoint"):
        make_controller(PolicyConfig(id="p3", checkpoint="x.pt"), _Env())
    with pytest.raises(ValueError, match=r"cannot import controller factory"):
        make_controller(PolicyConfig(id="p4", controller="probe.nothing_here:f"), _Env())


def test_registered_factory_gets_checkpoint_and_must_write_action():
    seen = {}

    @register_controller("test_command_only")
    def factory(checkpoint, env, gain=1.0):
        seen["args"] = (checkpoint, gain)
        return _const(gain, keys=("command",))

    try:
        msg = r"policies\[nav\]: controller 'test_command_only' does not write \['action'\]"
        with pytest.raises(ValueError, match=msg):
            make_controller(PolicyConfig(id="nav", controller="test_command_only", checkpoint="ckpt.pt",
                                         params={"gain": 2.0}), _Env())
        assert seen["args"] == ("ckpt.pt", 2.0)
        with pytest.raises(ValueError, match="already registered"):
            register_controller("test_command_only")(lambda c, e: None)
    finally:
        controllers._REGISTRY.pop("test_command_only", None)


def test_mixture_dispatches_by_policy_index_and_scatters_state():
    a = _const(0.1, keys=("command", "action", ("nav", "memory")))
    b = _const(-0.2)
    mix = ControllerMixture([a, b])
    td = TensorDict({"pose": torch.zeros(4, 3), "policy_index": torch.tensor([1, 0, 1, 1])}, [4])
    out = mix(td)
    assert out["command"][:, 0].tolist() == pytest.approx([-0.2, 0.1, -0.2, -0.2])
    assert out["action"].shape == (4, 12)
    # A key only controller 0 writes exists for the whole batch, zero where it did not run.
    assert out["nav", "memory"][:, 0].tolist() == pytest.approx([0.0, 0.1, 0.0, 0.0])
    # No scene of a controller: it is not run.
    td = TensorDict({"pose": torch.zeros(2, 3), "policy_index": torch.tensor([0, 0])}, [2])
    assert mix(td)["command"][:, 0].tolist() == pytest.approx([0.1, 0.1])
    with pytest.raises(ValueError):
        ControllerMixture([])
