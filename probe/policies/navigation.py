"""π_nav: the blind navigation policy (PPO) on a 30 s history of its own motion.

The authors flattened 750 steps of the 8-d navigation observation into a 6000-input MLP. PROBE
keeps the same 30 s window but reads it strided: the newest step and every ``stride``-th step
before it (75 steps at stride 10, 0.4 s apart; 600 inputs). Pushing a box or stopping against a
static one changes the robot's motion over seconds, not within 40 ms, so the stride loses little
and makes the network (and every stored frame) 10× smaller, which is what lets it train on a CPU.

The critic is privileged: it also reads the boxes' ground truth (present, static, pose, size,
touched), which the actor never sees — the deployed policy stays blind. ``privileged_actor``
builds the sighted oracle instead, whose actor reads ``nav_critic_obs`` too: a reference benchmark
(``eval_navigation``'s ``oracle`` row), which collection and shipping refuse.

Keys: ``nav_obs`` (8) from :class:`~probe.policies.hierarchy.NavigationEnv`; ``nav_history``
(75 · 8) from :class:`StridedHistory`; ``nav_critic_obs`` (600 + 8 S); action ``command`` (3) in
[-0.4, 0.4] (TanhNormal).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from tensordict import TensorDictBase
from tensordict.nn import (AddStateIndependentNormalScale, InteractionType, ProbabilisticTensorDictModule,
                           TensorDictModule, TensorDictModuleBase, TensorDictSequential, interaction_type)
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.envs import Compose, Transform
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

from probe.policies.hierarchy import COMMAND_LIMIT, NAV_OBS_DIM
from probe.policies.inference import FrozenMLP

__all__ = ["NavPolicyConfig", "StridedHistory", "NavCriticInputs", "nav_transforms", "NavPolicy", "DeployedNav",
           "load_navigation_policy"]


@dataclass
class NavPolicyConfig:
    history_steps: int = 750  # 30 s at 25 Hz (the paper's H)
    stride: int = 10
    actor_hidden: list[int] = field(default_factory=lambda: [256, 128])
    critic_hidden: list[int] = field(default_factory=lambda: [256, 128])
    init_log_std: float = -0.5
    # The sighted oracle: the actor reads ``nav_critic_obs`` (the history and the boxes' ground truth)
    # like the critic. What a policy that knows the scene solves within the same budget is the
    # reference the blind policies' Hard target is set against; it is not the paper's blind π_nav,
    # so collection and shipping refuse it.
    privileged_actor: bool = False

    @property
    def n_taps(self) -> int:
        return (self.history_steps - 1) // self.stride + 1


class StridedHistory(Transform):
    """Keeps the last ``length`` values of ``in_key`` (B, D) in a ring buffer and writes the newest
    and every ``stride``-th older one, oldest first, flattened: ``out_key`` (B, taps · D).
    Steps before the episode's start are zeros."""

    def __init__(self, in_key="nav_obs", out_key="nav_history", length=750, stride=10, dim=NAV_OBS_DIM):
        super().__init__(in_keys=[in_key], out_keys=[out_key])
        self.length, self.stride, self.dim = length, stride, dim
        self.taps = (length - 1) // stride + 1
        # Tap distances from the newest step (a buffer: it follows the transform's device).
        self.register_buffer("_offsets", stride * torch.arange(self.taps - 1, -1, -1), persistent=False)
        self._buf = None
        self._ptr = 0

    def _ensure(self, value):
        if self._buf is None or self._buf.shape[0] != value.shape[0]:
            self._buf = torch.zeros(value.shape[0], self.length, self.dim, dtype=value.dtype)
            self._ptr = 0

    def _read(self):
        # Oldest first: ptr - (taps - 1) * stride, ..., ptr - stride, ptr.
        idx = (self._ptr - self._offsets) % self.length
        return self._buf[:, idx].flatten(1)

    def _call(self, td: TensorDictBase) -> TensorDictBase:
        value = td[self.in_keys[0]]
        self._ensure(value)
        self._ptr = (self._ptr + 1) % self.length
        self._buf[:, self._ptr] = value
        td.set(self.out_keys[0], self._read())
        return td

    def _reset(self, tensordict, tensordict_reset):
        value = tensordict_reset[self.in_keys[0]]
        self._ensure(value)
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict["_reset"].reshape(-1)
        else:
            mask = torch.ones(value.shape[0], dtype=torch.bool)
        self._buf[mask] = 0.0
        self._buf[mask, self._ptr] = value[mask]
        tensordict_reset.set(self.out_keys[0], self._read())
        return tensordict_reset

    def transform_observation_spec(self, spec: Composite) -> Composite:
        spec[self.out_keys[0]] = Unbounded(shape=(*spec.shape, self.taps * self.dim), device=spec.device)
        return spec


class NavCriticInputs(Transform):
    """``nav_critic_obs`` = [nav_history, boxes' present, static, x/4, y, yaw/π, w, l/1.7, touched] (privileged)."""

    def __init__(self):
        super().__init__(in_keys=[], out_keys=["nav_critic_obs"])
        self.register_buffer("_size_scale", torch.tensor([1.0, 1 / 1.7]), persistent=False)

    def _call(self, td: TensorDictBase) -> TensorDictBase:
        ob = td["obstacles"]
        pose = ob["pose"]
        scaled = torch.stack([pose[..., 0] * 0.25, pose[..., 1], pose[..., 2] / torch.pi], -1)
        size = ob["size"] * self._size_scale
        boxes = torch.cat([ob["present"].float()[..., None], ob["static"].float()[..., None], scaled, size,
                           ob["touched"].float()[..., None]], -1)
        td.set("nav_critic_obs", torch.cat([td["nav_history"], boxes.flatten(-2)], -1))
        return td

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, spec: Composite) -> Composite:
        s = spec["obstacles", "pose"].shape[-2]
        dim = spec["nav_history"].shape[-1] + 8 * s
        spec["nav_critic_obs"] = Unbounded(shape=(*spec.shape, dim), device=spec.device)
        return spec


def nav_transforms(cfg: NavPolicyConfig, critic_inputs: bool = True) -> Compose:
    """π_nav's env-side inputs: ``nav_history``, and ``nav_critic_obs`` where a critic or the sighted
    oracle reads it (training, the reference row); blind deployed actors read the history only."""
    history = StridedHistory(length=cfg.history_steps, stride=cfg.stride)
    return Compose(history, NavCriticInputs()) if critic_inputs else Compose(history)


class NavPolicy(nn.Module):
    """π_nav's actor (TanhNormal in [-0.4, 0.4]³) and privileged critic.

    >>> from tensordict import TensorDict
    >>> policy = NavPolicy(NavPolicyConfig(actor_hidden=[16], critic_hidden=[16]), n_slots=3)
    >>> td = TensorDict({"nav_history": torch.zeros(2, 600)}, [2])
    >>> policy.actor(td)["command"].abs().max() <= 0.4
    tensor(True)
    """

    def __init__(self, cfg: NavPolicyConfig = NavPolicyConfig(), n_slots: int = 3):
        super().__init__()
        self.config, self.n_slots = cfg, n_slots
        inputs = cfg.n_taps * NAV_OBS_DIM
        critic_inputs = inputs + 8 * n_slots  # nav_critic_obs: the history and 8 ground-truth values per box
        # What the actor reads: the history (blind), or the critic's inputs (the sighted oracle).
        self.actor_key, actor_inputs = ("nav_critic_obs", critic_inputs) if cfg.privileged_actor \
            else ("nav_history", inputs)
        self.actor_net = MLP(in_features=actor_inputs, out_features=3, num_cells=cfg.actor_hidden,
                             activation_class=nn.ELU)
        last = [m for m in self.actor_net.modules() if isinstance(m, nn.Linear)][-1]
        nn.init.uniform_(last.weight, -1e-3, 1e-3)
        nn.init.zeros_(last.bias)
        self.scale_net = AddStateIndependentNormalScale(3, init_value=cfg.init_log_std)
        self.critic_net = MLP(in_features=critic_inputs, out_features=1, num_cells=cfg.critic_hidden,
                              activation_class=nn.ELU)
        mean = TensorDictModule(self.actor_net, in_keys=[self.actor_key], out_keys=["nav_mean"])
        scale = TensorDictModule(self.scale_net, in_keys=["nav_mean"], out_keys=["loc", "scale"])
        self.actor = ProbabilisticActor(
            TensorDictSequential(mean, scale), in_keys=["loc", "scale"], out_keys=["command"],
            distribution_class=TanhNormal, distribution_kwargs={"low": -COMMAND_LIMIT, "high": COMMAND_LIMIT},
            return_log_prob=True,
        )
        self.critic = ValueOperator(self.critic_net, in_keys=["nav_critic_obs"])

    def config_dict(self) -> dict:
        cfg = asdict(self.config)
        if not cfg["privileged_actor"]:
            # A blind policy's config reads as it did before the oracle option existed, so its
            # checkpoints (shipped, and those a resumed run compares against) keep their bytes.
            del cfg["privileged_actor"]
        return {**cfg, "n_slots": self.n_slots}

    @property
    def deployed(self) -> "DeployedNav":
        """The actor as deployed: ``nav_history -> command`` without building the distribution when
        the action is deterministic (see :class:`DeployedNav`). A property: no weights of its own."""
        return DeployedNav(self)


class DeployedNav(TensorDictModuleBase):
    """π_nav's actor for rollouts: ``nav_history`` (B, taps · 8) -> ``command`` (B, 3)
    (the oracle's: ``nav_critic_obs`` (B, taps · 8 + 8 S) -> ``command``).

    Under deterministic interaction (the actor's default, and what evaluation and collection use)
    the command is the TanhNormal's deterministic sample, computed as the distribution computes
    it (the same tanh and affine transforms on the same mean), so it equals ``policy.actor``'s
    bit for bit, without the distribution, its log-probability and the TensorDict plumbing
    (most of the actor's cost at small batches). Any other interaction type runs ``policy.actor``
    itself, which also writes ``loc``, ``scale`` and the log-probability.
    """

    def __init__(self, policy: NavPolicy):
        super().__init__()
        self.actor, self.actor_net = policy.actor, policy.actor_net
        self._mean = FrozenMLP(policy.actor_net)
        self.in_keys, self.out_keys = [policy.actor_key], ["command"]
        prob = [m for m in policy.actor.modules() if isinstance(m, ProbabilisticTensorDictModule)][0]
        self._default = prob.default_interaction_type
        # The transforms TanhNormal(low=-0.4, high=0.4) applies to its mean (SafeTanh, then affine).
        self._transforms = TanhNormal(torch.zeros(1, 3), torch.ones(1, 3), **prob.distribution_kwargs).transforms

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        if (interaction_type() or self._default) is not InteractionType.DETERMINISTIC:
            return self.actor(td)
        m = self._mean(td.get(self.in_keys[0]))  # the Normal's mean: AddStateIndependentNormalScale passes it on
        for t in self._transforms:
            m = t(m)
        td.set("command", m)
        return td


def load_navigation_policy(path: str, *, blind_for: str | None = None) -> tuple[NavPolicy, dict]:
    """Loads a shipped (``navigation``) or training (``navigation_train``) π_nav checkpoint, blind or
    the sighted oracle (``policy.config.privileged_actor``). ``blind_for`` names a caller that must
    run blind (e.g. "collection"): then an oracle is refused with a CheckpointError naming the file."""
    from probe.checkpoint import CheckpointError, load_checkpoint

    try:
        ck = load_checkpoint(path, "navigation")
    except CheckpointError as e:
        if "expected 'navigation'" not in str(e):
            raise
        ck = load_checkpoint(path, "navigation_train")
    arch = dict(ck["config"]["policy"])
    n_slots = arch.pop("n_slots", 3)
    try:
        policy = NavPolicy(NavPolicyConfig(**arch), n_slots=n_slots)
        policy.load_state_dict(ck["state"]["policy"])
    except (TypeError, RuntimeError) as e:
        raise CheckpointError(f"{path}: weights or config do not match NavPolicy ({e})") from None
    if blind_for and policy.config.privileged_actor:
        raise CheckpointError(f"{path}: a sighted oracle π_nav (policy.privileged_actor), a benchmark "
                              f"reference only; {blind_for} runs blind π_nav checkpoints")
    policy.eval()
    return policy, ck.get("meta", {})
