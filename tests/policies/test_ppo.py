import torch
from tensordict import TensorDict
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.envs import ExplorationType, set_exploration_type
from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from probe.policies.ppo import PPOConfig, PPOUpdater


class _Const(nn.Module):
    def __init__(self, value):
        super().__init__()
        self.value = value

    def forward(self, obs):
        return torch.full(obs.shape[:-1] + (1,), self.value)


def test_gae_hand_computed():
    # One env, 3 steps, rewards (1, 0, 2), V ≡ 0.5, episode ends (terminated) after step 3.
    gamma, lam = 0.9, 0.8
    obs = torch.zeros(1, 3, 1)
    td = TensorDict({
        "obs": obs, "next": {"obs": obs, "reward": torch.tensor([[[1.0], [0.0], [2.0]]]),
                             "done": torch.tensor([[[False], [False], [True]]]),
                             "terminated": torch.tensor([[[False], [False], [True]]])},
    }, [1, 3])
    gae = GAE(gamma=gamma, lmbda=lam, value_network=ValueOperator(_Const(0.5), in_keys=["obs"]), average_gae=False)
    gae(td)
    # δ_t = r_t + γ V(s_{t+1}) (1 - term) - V(s_t)
    d0 = 1.0 + 0.9 * 0.5 - 0.5  # 0.95
    d1 = 0.0 + 0.9 * 0.5 - 0.5  # -0.05
    d2 = 2.0 - 0.5  # 1.5 (terminal: no bootstrap)
    a2 = d2
    a1 = d1 + gamma * lam * a2  # -0.05 + 0.72 * 1.5 = 1.03
    a0 = d0 + gamma * lam * a1  # 0.95 + 0.72 * 1.03 = 1.6916
    assert torch.allclose(td["advantage"].flatten(), torch.tensor([a0, a1, a2]), atol=1e-6)
    assert torch.allclose(td["value_target"].flatten(), torch.tensor([a0, a1, a2]) + 0.5, atol=1e-6)


def test_ppo_update_solves_a_bandit():
    """One-step bandit with reward -(a - 2)²: PPO moves the policy mean from 0 to about 2."""
    torch.manual_seed(0)
    mean = TensorDictModule(nn.Linear(1, 1), in_keys=["obs"], out_keys=["mean"])
    nn.init.zeros_(mean.module.weight)
    nn.init.zeros_(mean.module.bias)
    scale = TensorDictModule(AddStateIndependentNormalScale(1, init_value=0.0), in_keys=["mean"], out_keys=["loc", "scale"])
    actor = ProbabilisticActor(TensorDictSequential(mean, scale), in_keys=["loc", "scale"], out_keys=["action"],
                               distribution_class=IndependentNormal, return_log_prob=True)
    critic = ValueOperator(nn.Linear(1, 1), in_keys=["obs"])
    loss_fn = ClipPPOLoss(actor, critic, entropy_coeff=0.0, normalize_advantage=True, loss_critic_type="l2")
    cfg = PPOConfig(epochs=4, minibatches=2, lr=0.05, desired_kl=0.0, gamma=0.0, lmbda=1.0)
    params = list(actor.parameters()) + list(critic.parameters())
    updater = PPOUpdater(loss_fn, torch.optim.Adam(params, lr=cfg.lr), params, cfg, frames_per_batch=256)
    gae = GAE(gamma=0.0, lmbda=1.0, value_network=critic)
    n = 256
    for _ in range(40):
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            td = actor(TensorDict({"obs": torch.ones(n, 1)}, [n]))
            a = td["action"]
            td["next"] = TensorDict({"obs": torch.ones(n, 1), "reward": -(a - 2.0) ** 2,
                                     "done": torch.ones(n, 1, dtype=torch.bool),
                                     "terminated": torch.ones(n, 1, dtype=torch.bool)}, [n])
            gae(td)
        updater.update(td)
    with torch.no_grad():
        mu = actor(TensorDict({"obs": torch.ones(1, 1)}, [1]))["loc"].item()
    assert abs(mu - 2.0) < 0.3


def test_kl_adaptive_learning_rate_lowers_lr_on_large_steps():
    torch.manual_seed(0)
    mean = TensorDictModule(nn.Linear(1, 1), in_keys=["obs"], out_keys=["mean"])
    scale = TensorDictModule(AddStateIndependentNormalScale(1, init_value=-2.0), in_keys=["mean"], out_keys=["loc", "scale"])
    actor = ProbabilisticActor(TensorDictSequential(mean, scale), in_keys=["loc", "scale"], out_keys=["action"],
                               distribution_class=IndependentNormal, return_log_prob=True)
    critic = ValueOperator(nn.Linear(1, 1), in_keys=["obs"])
    loss_fn = ClipPPOLoss(actor, critic, entropy_coeff=0.0, normalize_advantage=True)
    cfg = PPOConfig(epochs=1, minibatches=1, lr=1.0, desired_kl=0.01)
    params = list(actor.parameters()) + list(critic.parameters())
    updater = PPOUpdater(loss_fn, torch.optim.Adam(params, lr=1.0), params, cfg, frames_per_batch=64)
    gae = GAE(gamma=0.0, lmbda=1.0, value_network=critic)
    for _ in range(3):
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            td = actor(TensorDict({"obs": torch.ones(64, 1)}, [64]))
            td["next"] = TensorDict({"obs": torch.ones(64, 1), "reward": td["action"],
                                     "done": torch.ones(64, 1, dtype=torch.bool),
                                     "terminated": torch.ones(64, 1, dtype=torch.bool)}, [64])
            gae(td)
        updater.update(td)
    assert updater.lr < 1.0  # lr 1 moves a std-0.14 policy far: the KL schedule backs off


def _bandit_update(**device):
    """One PPO update of a fresh 1-d bandit policy (seeded); returns its parameters after it."""
    torch.manual_seed(0)
    mean = TensorDictModule(nn.Linear(1, 1), in_keys=["obs"], out_keys=["mean"])
    scale = TensorDictModule(AddStateIndependentNormalScale(1, init_value=0.0), in_keys=["mean"], out_keys=["loc", "scale"])
    actor = ProbabilisticActor(TensorDictSequential(mean, scale), in_keys=["loc", "scale"], out_keys=["action"],
                               distribution_class=IndependentNormal, return_log_prob=True)
    critic = ValueOperator(nn.Linear(1, 1), in_keys=["obs"])
    loss_fn = ClipPPOLoss(actor, critic, entropy_coeff=0.0, normalize_advantage=True)
    cfg = PPOConfig(epochs=2, minibatches=2, lr=0.05)
    params = list(actor.parameters()) + list(critic.parameters())
    updater = PPOUpdater(loss_fn, torch.optim.Adam(params, lr=cfg.lr), params, cfg, frames_per_batch=32, **device)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        td = actor(TensorDict({"obs": torch.ones(32, 1)}, [32]))
        td["next"] = TensorDict({"obs": torch.ones(32, 1), "reward": -(td["action"] - 2.0) ** 2,
                                 "done": torch.ones(32, 1, dtype=torch.bool),
                                 "terminated": torch.ones(32, 1, dtype=torch.bool)}, [32])
        GAE(gamma=0.0, lmbda=1.0, value_network=critic)(td)
    stats = updater.update(td)
    assert updater.buffer.storage.device == torch.device("cpu")  # the batch is stored where the networks are
    return stats, [p.detach().clone() for p in params]


def test_device_cpu_updates_as_the_default():
    (stats_a, a), (stats_b, b) = _bandit_update(), _bandit_update(device="cpu")
    assert stats_a == stats_b
    assert all(torch.equal(x, y) for x, y in zip(a, b))
