"""Sensor realism: the simulated ORM inputs degraded as a real Go1 would record them.

The simulator hands the ORM exact joint angles, velocities and torques and the true base pose.
A Go1 reads its joint angles from motor encoders behind a gearbox, its joint velocities from
the motor driver, its joint torques from the motor current (no torque sensor), and its pose
from leg-inertial odometry that drifts; the samples reach the logger a little late and at
jittered times. :class:`SensorRealism` applies all of that to sampled trajectories, with the
magnitudes of a :class:`SensorModel`, so that the ORM can be trained on (``train_orm
sensor_realism={}``) and scored on (:mod:`probe.eval.sensor_table`) such inputs.

What each component does (per trajectory of a batch; T steps at ``dt``):

=========================  ====================================================================
component                  model
=========================  ====================================================================
timestamp jitter           each step i is sampled at τ_i = i·dt + δ_i, δ_i ~ N(0, ``jitter_s``)
                           clipped to ±0.45·dt (first and last real step exact), the sensor
                           errors below are added to those samples, and the samples are
                           resampled back to the grid by linear interpolation in τ: a linear
                           signal comes back unchanged, curvature between samples does not.
joint_pos (rad)            + N(0, ``joint_pos_noise``), then rounded to ``joint_pos_step``
                           (the encoder's quantum at the joint).
joint_vel (rad/s)          + N(0, ``joint_vel_noise``).
joint_torque (Nm)          τ·g_j + o_j + N(0, ``torque_noise``): per-joint gain
                           g_j ~ U(1 ± ``torque_scale``) and offset o_j ~ N(0, ``torque_offset``)
                           drawn once per trajectory (current-to-torque constant and friction
                           of each motor).
pose (x, y m; yaw rad)     odometry in the start frame: xy·(1 + ε) + W, ε ~ N(0, ``odom_scale``)
                           once per trajectory (the leg odometry's scale error), W a random
                           walk with N(0, ``odom_walk``²·|Δxy|) increments (drift grows with the
                           distance walked, none while standing); yaw + a random walk of
                           N(0, ``yaw_walk``²·dt) increments (gyro bias); then white noise
                           N(0, ``pose_noise_xy``) on x, y and N(0, ``pose_noise_yaw``) on yaw.
                           Drift is 0 at the first step (the start frame).
latency                    every channel delayed by ``latency_steps`` steps (the first value
                           repeated at the start): causal, as a late sample is.
=========================  ====================================================================

Magnitudes (the defaults of :class:`SensorModel`) and where they come from:

======================  ============  ==============================================================
field                   default       source
======================  ============  ==============================================================
joint_pos_step          3.0e-5 rad    Go1 joint actuator (Unitree GO-M8010-6 family, 23.7 Nm, gear
                                      ratio 6.33: ``UNITREE_GO_M8010_6_REDUCTION_RATIO`` in Unitree's
                                      motor headers); its feedback word carries the rotor angle in
                                      q15 rad (``ris_protocol.h``: ``int32_t pos ... (q15)``). The
                                      encoder's own bit count is not published: a 15-bit single-turn
                                      rotor encoder is assumed (2π / 2¹⁵ / 6.33), coarser than the
                                      feedback word — conservative.
joint_pos_noise         0.0058 rad    legged_gym ``noise_scales.dof_pos = 0.01`` (uniform ±0.01 rad,
                                      the noise Go1 sim-to-real policies are trained under, e.g.
                                      Walk These Ways): the same variance as a Gaussian,
                                      0.01/√3. An upper bound for encoder noise — conservative.
joint_vel_noise         0.87 rad/s    legged_gym ``noise_scales.dof_vel = 1.5`` (uniform ±1.5 rad/s),
                                      as a Gaussian of the same variance (1.5/√3).
torque_scale            0.10          Walk These Ways ``go1_config.py``: ``motor_strength_range =
                                      [0.9, 1.1]`` (±10 % torque per motor, what Go1 policies need
                                      to transfer); the Go1 SDK's ``tauEst`` "is computed based on
                                      the motor current, which can be noisy" (walk-these-ways
                                      issue #34).
torque_offset           0.25 Nm       not published: chosen, ≈ 1 % of the 23.7 Nm peak (friction /
                                      cogging left in a current-based estimate) — conservative.
torque_noise            0.5 Nm        not published: chosen, ≈ 2 % of the 23.7 Nm peak —
                                      conservative.
odom_scale              0.02          proprioceptive (IMU + leg) odometry closes a ~120 m loop
                                      with 2.21 m error on a Unitree Go2 (Sun & Mao, "Contact-
                                      Anchored Proprioceptive Odometry for Quadruped Robots",
                                      arXiv 2602.17393): ≈ 1.8 % of distance, rounded up. Unitree's
                                      own odometry (``HighState.position``) is documented as
                                      "usually drift" (unitree_legged_msgs/HighState.msg).
odom_walk               0.02 m/√m     not published as such: chosen so that the random part
                                      matches the same ≈ 2 % over the 1–4 m an episode walks.
yaw_walk                0.005 rad/√s  not published for the Go1's IMU: chosen (≈ 1.6° after 30 s)
                                      — conservative.
pose_noise_xy / _yaw    0.005 m / rad not published: chosen — conservative.
latency_steps           1 (40 ms)     the low-level loop runs at 500 Hz (Unitree SDK examples,
                                      ``dt = 0.002``); a 25 Hz pipeline that reads the state of
                                      the previous frame is one step late: chosen — conservative.
jitter_s                0.003 s       "a few milliseconds of jitter, as on a real robot's bus"
                                      (the logs of issue 35); not a published figure.
======================  ============  ==============================================================

Randomness: one stream per call, drawn in a fixed order: from the global torch RNG (training,
as :class:`~probe.data.augment.MirrorCorridor`, so a resumed run continues the same stream) or
from ``generator`` (test-time degradation, one seeded generator per scene).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.transforms import Transform

from probe.config import constrained

__all__ = ["SensorModel", "SensorRealism"]

#: Largest jitter as a fraction of the step: keeps the sample times in order.
MAX_JITTER_STEPS = 0.45


@dataclass
class SensorModel:
    """Magnitudes of the sensor degradation (module docstring: the model and the sources).

    Standard deviations unless said otherwise; 0 turns a component off.
    """

    joint_pos_noise: float = constrained(0.0058, ge=0.0)  # rad
    joint_pos_step: float = constrained(3.0e-5, ge=0.0)  # rad, encoder quantum at the joint
    joint_vel_noise: float = constrained(0.87, ge=0.0)  # rad/s
    torque_scale: float = constrained(0.10, ge=0.0, lt=1.0)  # half-width of the per-joint gain U(1 ± a)
    torque_offset: float = constrained(0.25, ge=0.0)  # Nm, per joint and trajectory
    torque_noise: float = constrained(0.5, ge=0.0)  # Nm
    odom_scale: float = constrained(0.02, ge=0.0)  # scale error of the odometry's displacement
    odom_walk: float = constrained(0.02, ge=0.0)  # m/√m walked, x and y
    yaw_walk: float = constrained(0.005, ge=0.0)  # rad/√s
    pose_noise_xy: float = constrained(0.005, ge=0.0)  # m
    pose_noise_yaw: float = constrained(0.005, ge=0.0)  # rad
    latency_steps: int = constrained(1, ge=0)  # steps of dt
    jitter_s: float = constrained(0.003, ge=0.0)  # s
    dt: float = constrained(0.04, gt=0.0)  # s, the input rate (25 Hz)

    def __post_init__(self) -> None:
        bad = [f.name for f in fields(self) if not getattr(self, f.name) >= 0]
        if bad:
            raise ValueError(f"SensorModel: {bad} must be >= 0")
        if not self.torque_scale < 1.0:
            raise ValueError(f"SensorModel: torque_scale must be < 1, got {self.torque_scale}")

    @classmethod
    def off(cls, **on) -> "SensorModel":
        """Every component off (the identity), except those given: ``SensorModel.off(latency_steps=2)``."""
        zero = {f.name: 0 for f in fields(cls) if f.name != "dt"}
        return cls(**(zero | on))

    def scaled(self, factor: float) -> "SensorModel":
        """Every magnitude × ``factor`` (latency rounded), for sweeps of the degradation."""
        out = {f.name: getattr(self, f.name) * factor for f in fields(self) if f.name not in ("dt", "latency_steps")}
        return replace(self, **out, latency_steps=int(round(self.latency_steps * factor)))


def _normal(shape, gen, like: torch.Tensor) -> torch.Tensor:
    return torch.randn(shape, generator=gen, dtype=like.dtype).to(like.device)


def _uniform(shape, gen, like: torch.Tensor) -> torch.Tensor:
    return torch.rand(shape, generator=gen, dtype=like.dtype).to(like.device)


def sample_at(x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """``x`` (B, T, d) on the grid 0..T-1, linearly interpolated at fractional steps ``tau`` (B, T).

    Extrapolates linearly past the ends (a linear signal stays exact everywhere)."""
    T = x.shape[1]
    lo = tau.floor().clamp(0, T - 2).long()
    w = (tau - lo.to(tau.dtype)).unsqueeze(-1)
    x_lo = x.gather(1, lo.unsqueeze(-1).expand(-1, -1, x.shape[-1]))
    x_hi = x.gather(1, (lo + 1).unsqueeze(-1).expand(-1, -1, x.shape[-1]))
    return x_lo + w * (x_hi - x_lo)


def resample_to_grid(v: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """Samples ``v`` (B, T, d) taken at steps ``tau`` (B, T; increasing, |tau_k − k| < 0.5)
    linearly interpolated back to the grid 0..T-1 (extrapolated at the ends)."""
    T = v.shape[1]
    k = torch.arange(T, dtype=tau.dtype, device=tau.device).expand_as(tau)
    # Grid point k lies between samples k-1 and k (tau_k >= k) or k and k+1 (tau_k < k).
    lo = torch.where(tau < k, k, k - 1).long().clamp(0, T - 2)
    t_lo, t_hi = tau.gather(1, lo), tau.gather(1, lo + 1)
    w = ((k - t_lo) / (t_hi - t_lo)).unsqueeze(-1)
    v_lo = v.gather(1, lo.unsqueeze(-1).expand(-1, -1, v.shape[-1]))
    v_hi = v.gather(1, (lo + 1).unsqueeze(-1).expand(-1, -1, v.shape[-1]))
    return v_lo + w * (v_hi - v_lo)


def delay(x: torch.Tensor, steps: int) -> torch.Tensor:
    """``x`` (B, T, d) delayed by ``steps``: out[:, t] = x[:, max(t − steps, 0)]."""
    if steps <= 0:
        return x
    T = x.shape[1]
    idx = (torch.arange(T, device=x.device) - steps).clamp(min=0)
    return x[:, idx]


class SensorRealism(Transform):
    """Degrades the simulated ORM inputs of sampled trajectories as a real Go1 records them.

    For ``ReplayBuffer(transform=...)`` (training) or a single episode (test time):
    ``forward(td)`` takes a batch ``[B, T]`` (or ``[T]``) and returns it with ``joint_pos``,
    ``joint_vel``, ``joint_torque`` (…, T, 12) and ``pose`` (…, T, 3; start frame) replaced by
    their degraded versions (module docstring). Labels, ``command`` and ``mask`` are unchanged.
    With a ``"mask"`` key (padding after each trajectory's end), the jitter stays inside each
    trajectory's real steps; the other components are causal, so padding never reaches a real step.

    Args:
        model: the magnitudes; default :class:`SensorModel` ().
        generator: draw from this ``torch.Generator`` (test time, one seeded per scene) instead
            of the global torch RNG (training).
        prob: the share of trajectories degraded; the others pass unchanged (training on both,
            so that the model stays as good on clean inputs). Drawn last, per trajectory.
        keys: the channel keys (joint_pos, joint_vel, joint_torque, pose), in that order.

    >>> from tensordict import TensorDict
    >>> td = TensorDict({"joint_pos": torch.zeros(5, 12), "joint_vel": torch.zeros(5, 12),
    ...                  "joint_torque": torch.zeros(5, 12), "pose": torch.zeros(5, 3)}, [5])
    >>> out = SensorRealism(SensorModel.off(latency_steps=1))(td.clone())
    >>> bool((out["pose"] == 0).all())
    True
    """

    def __init__(self, model: SensorModel | None = None, *, generator: torch.Generator | None = None,
                 keys: Sequence[NestedKey] = ("joint_pos", "joint_vel", "joint_torque", "pose"),
                 prob: float = 1.0) -> None:
        super().__init__(in_keys=[], out_keys=[])
        self.model = model if model is not None else SensorModel()
        self.generator = generator
        if not 0.0 <= prob <= 1.0:
            raise ValueError(f"SensorRealism: prob must be in [0, 1], got {prob!r}")
        self.prob = float(prob)
        if len(keys) != 4:
            raise ValueError(f"SensorRealism: keys must name joint_pos, joint_vel, joint_torque, pose; got {list(keys)}")
        self.keys = list(keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        if len(batch) not in (1, 2):
            raise ValueError(f"SensorRealism expects a batch [B, T] or [T], got {list(batch)}")
        single = len(batch) == 1
        present = tensordict.keys(include_nested=True)
        missing = [k for k in self.keys if k not in present]
        if missing:
            raise KeyError(f"SensorRealism: the batch has no {missing}")
        chans = [tensordict.get(k) for k in self.keys]
        chans = [c.unsqueeze(0) if single else c for c in chans]  # (B, T, d)
        mask = tensordict.get("mask") if "mask" in present else None
        if mask is not None and single:
            mask = mask.unsqueeze(0)
        out = self.degrade(*chans, mask=mask)
        for k, v in zip(self.keys, out):
            tensordict.set(k, v[0] if single else v)
        return tensordict

    def degrade(self, q, qd, tau, pose, *, mask=None):
        """The four channels (B, T, d) degraded; ``mask`` (B, T) bool marks the real steps (None: all).

        Draws, in this order: jitter (B, T), joint_pos noise, joint_vel noise, torque gain (B, 12),
        torque offset (B, 12), torque noise, odometry scale (B,), xy walk (B, T, 2), yaw walk
        (B, T), pose noise (B, T, 3) — each drawn whether or not its magnitude is 0, so one
        component's magnitude never changes another's draws — and last, with ``prob`` < 1, which
        trajectories are degraded (B,)."""
        m, gen = self.model, self.generator
        B, T = q.shape[:2]
        clean = (q, qd, tau, pose)
        q, qd, tau, pose = (c.clone() for c in clean)
        ref = pose
        # --- timing: the sample instants, in steps.
        jitter = _normal((B, T), gen, ref)
        tau_s = None
        if m.jitter_s > 0 and T >= 3:
            length = mask.sum(-1) if mask is not None else torch.full((B,), T, device=ref.device)
            k = torch.arange(T, device=ref.device).expand(B, T)
            interior = (k > 0) & (k < (length[:, None] - 1))  # first and last real step exact
            bound = MAX_JITTER_STEPS
            delta = (jitter * (m.jitter_s / m.dt)).clamp(-bound, bound) * interior
            tau_s = k.to(ref.dtype) + delta
            q, qd, tau, pose = (sample_at(c, tau_s) for c in (q, qd, tau, pose))
        # --- sensors, at the sample instants.
        q = q + m.joint_pos_noise * _normal(q.shape, gen, q)
        if m.joint_pos_step > 0:
            q = torch.round(q / m.joint_pos_step) * m.joint_pos_step
        qd = qd + m.joint_vel_noise * _normal(qd.shape, gen, qd)
        nj = tau.shape[-1]
        gain = 1.0 + m.torque_scale * (2.0 * _uniform((B, nj), gen, tau) - 1.0)
        offset = m.torque_offset * _normal((B, nj), gen, tau)
        tau = tau * gain[:, None] + offset[:, None] + m.torque_noise * _normal(tau.shape, gen, tau)
        pose = self._odometry(pose, gen)
        # --- the logger: resampled to the grid with the sample times, then late.
        if tau_s is not None:
            q, qd, tau, pose = (resample_to_grid(c, tau_s) for c in (q, qd, tau, pose))
        out = tuple(delay(c, m.latency_steps) for c in (q, qd, tau, pose))
        if self.prob < 1.0:
            degraded = (_uniform((B,), gen, ref) < self.prob).view(B, 1, 1)
            out = tuple(torch.where(degraded, o, c) for o, c in zip(out, clean))
        return out

    def _odometry(self, pose: torch.Tensor, gen) -> torch.Tensor:
        """Pose (B, T, 3) in the start frame → odometry: scale error, distance-driven xy walk,
        yaw walk, white noise (module docstring)."""
        m = self.model
        B, T = pose.shape[:2]
        scale = 1.0 + m.odom_scale * _normal((B,), gen, pose)
        walk_xy = _normal((B, T, 2), gen, pose)
        walk_yaw = _normal((B, T), gen, pose)
        noise = _normal((B, T, 3), gen, pose)
        xy, yaw = pose[..., :2], pose[..., 2]
        # Distance walked in each step (0 at the first): the xy drift grows with it.
        step = torch.zeros_like(yaw)
        step[:, 1:] = (xy[:, 1:] - xy[:, :-1]).norm(dim=-1)
        drift_xy = torch.cumsum(m.odom_walk * step.sqrt().unsqueeze(-1) * walk_xy, dim=1)
        walk_yaw = walk_yaw.clone()
        walk_yaw[:, 0] = 0.0  # no drift at the start frame
        drift_yaw = torch.cumsum(m.yaw_walk * math.sqrt(m.dt) * walk_yaw, dim=1)
        # The scale error acts on the displacement from the first pose (a shifted corridor,
        # probe.data.ShiftCorridor, starts away from the origin).
        xy0 = xy[:, :1]
        xy = xy0 + (xy - xy0) * scale[:, None, None] + drift_xy + m.pose_noise_xy * noise[..., :2]
        yaw = yaw + drift_yaw + m.pose_noise_yaw * noise[..., 2]
        return torch.cat([xy, yaw.unsqueeze(-1)], -1)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError("SensorRealism degrades sampled training data (ReplayBuffer(transform=...)) "
                           "or saved episodes, not an env")
