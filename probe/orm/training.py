"""Training the ORM on the curated trajectory dataset (the ``train_orm`` recipe's body).

    probe run train_orm --config train_orm_cpu

Reads the replay buffer written by ``collect`` (whole trajectories from their start, cropped to
``max_len`` steps at 25 Hz), holds out a validation split by scene seed, and minimises the
paper's masked loss (:class:`probe.orm.ORMLoss`) with Adam and ReduceLROnPlateau on the
validation loss (the authors' ×0.5 / 5). Each epoch ends with an atomic checkpoint
(``checkpoint.pt``, also written every ``checkpoint_every_steps`` inside an epoch;
``resume=true`` continues from it) and the model alone in ``orm.pt``;
validation metrics (loss terms, rotated IoU and errors at t_final) go to the logger and
``metrics.json``. With ``ship_dir`` set the final model and a manifest are written there.
``device: cuda`` trains on the GPU (model, loss, optimiser state and each sampled batch there;
sampling and augmentation stay on the CPU); checkpoints hold CPU tensors either way
(:mod:`probe.devices`), so a run resumes on either device.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import time
import warnings
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np
import torch
from torchrl.envs.transforms import Compose
from torchrl.record.loggers import CSVLogger
from tqdm import tqdm

from probe.config import constrained
from probe.checkpoint import CheckpointError, atomic_write_json, file_sha256, git_commit, load_checkpoint, save_checkpoint
from probe.data import MirrorCorridor, ShiftCorridor, TrajectoryDataset, read_manifest
from probe.data.curation import CONTACT_MODES
from probe.data.sensors import SensorModel, SensorRealism
from probe.devices import DEVICES, cuda_rng_state, resolve_device, set_cuda_rng_state, to_cpu
from probe.orm import ORM, ORMConfig, ORMLoss, load_orm_checkpoint, save_orm_checkpoint
from probe.orm.reconstructor import RATE_HZ, DeploySettings
from probe.orm.streaming import native_bf16_ok
from probe.seeding import rng_state, seed_everything, set_rng_state


@dataclass
class LossWeights:
    """ORMLoss weights (probe.orm.ORMLoss); the defaults are the authors' (GUIDE §2)."""

    alpha_contact: float = 1.0 / 3.0
    alpha_static: float = 1.0
    # Per coordinate of the normalised pose (x·0.25, y, yaw/π): in metres the x weight is
    # 5·0.25² ≈ 0.31 against y's 10, so x errors barely count unless raised here.
    alpha_pose: tuple[float, float, float] = (5.0, 10.0, 20.0)
    alpha_size: float = 3.0
    # Rotated-IoU term α·(1 − IoU) in the window (0: off): the metric of Table I, which the
    # squared errors' mean box misses where a box may lie on either side of the path.
    alpha_iou: float = 0.0


@dataclass
class Config:
    output_dir: str = "outputs/train_orm"
    seed: int = constrained(0, ge=0)
    # One dataset directory, or several (collections run with different seeds) trained on as one.
    dataset_dir: str | list[str] = "data/collect_cpu"
    selection: str = constrained("curated", choices=("curated", "all"))  # the curated subset, or all
    val_fraction: float = constrained(0.1, gt=0.0, lt=1.0)
    orm: ORMConfig = field(default_factory=lambda: ORMConfig.cpu(autocast_dtype="bfloat16"))
    loss: LossWeights = field(default_factory=LossWeights)
    epochs: int = constrained(5, ge=1)
    batch_size: int = constrained(16, ge=1)
    max_len: int = constrained(750, ge=1)  # steps at 25 Hz (30 s) from the start of each trajectory
    steps_per_epoch: int = constrained(0, ge=0)  # 0: one pass over the training split
    # Sampling weight of a training trajectory per contact mode (probe.data.curation.CONTACT_MODES;
    # unlisted modes 1). Curation can only prune; this oversamples a mode the data is short of.
    # Validation stays uniform.
    mode_oversampling: dict[str, float] = field(default_factory=dict)
    # Batches of similar-length trajectories: draw this many batches at once and sort them by
    # length (probe.data.TrajectorySampler.group_by_length; 0: off). Fewer padded steps per epoch.
    length_grouping: int = constrained(0, ge=0)
    # Probability that a training trajectory is reflected about the corridor's centre line
    # (probe.data.MirrorCorridor: the scene, the robot and the labels are symmetric). Validation
    # is never reflected.
    mirror_prob: float = constrained(0.0, ge=0.0, le=1.0)
    # Half-width (m) of a uniform shift of each training trajectory along the corridor
    # (probe.data.ShiftCorridor: robot and boxes together, x only; 0: off). Validation is never shifted.
    shift_x: float = constrained(0.0, ge=0.0)
    # Degrade the training split's inputs as a real Go1 records them (probe.data.sensors.SensorRealism:
    # encoder noise and quantum, velocity noise, torque from motor current, drifting odometry,
    # latency, timestamp jitter; null: off). `sensor_realism={}` takes the Go1 magnitudes of
    # probe.data.sensors.SensorModel; `sensor_realism.torque_noise=0.2` changes one. Validation stays clean.
    sensor_realism: SensorModel | None = None
    # The share of training trajectories degraded by sensor_realism (the others stay clean, so that
    # the model keeps its clean Table I while it learns the degraded inputs).
    sensor_realism_prob: float = constrained(1.0, ge=0.0, le=1.0)
    # Stop after the first epoch that ends past this wall time (0: run all epochs). Resumed runs
    # count the wall time already spent.
    max_wall_minutes: float = constrained(0.0, ge=0.0)
    lr: float = constrained(1e-4, gt=0.0)
    # "plateau": halve the rate when the validation loss stalls (plateau_factor, plateau_patience,
    # checked once per epoch). "cosine": decay per step from lr to lr_min over epochs ×
    # steps_per_epoch, after lr_warmup_steps of linear warm-up; size `epochs` to the wall budget,
    # since a run stopped by max_wall_minutes ends before the rate has decayed.
    lr_schedule: str = constrained("plateau", choices=("plateau", "cosine"))
    plateau_factor: float = constrained(0.5, gt=0.0, lt=1.0)
    plateau_patience: int = constrained(5, ge=0)
    lr_min: float = constrained(1e-5, ge=0.0)
    lr_warmup_steps: int = constrained(200, ge=0)
    # An ORM checkpoint (orm.pt) whose weights start the run (fine-tuning on more data, say);
    # its config must match `orm`. Ignored when resuming, which restores the run's own weights.
    init_from: str = ""
    # init_from may have fewer blocks than orm.n_layers: the extra ones are appended as the
    # identity, so the deeper model starts out computing what the checkpoint did.
    init_deepen: bool = False
    grad_clip: float = constrained(1.0, gt=0.0)
    # Validation batches sampled per epoch; 0: the whole validation split once, in order of length
    # (deterministic, so epochs and runs compare exactly).
    val_batches: int = constrained(0, ge=0)
    # How the trained model is run once deployed (mirror averaging, box filter, precision, contact
    # threshold): validation's iou_final_smoothed scores it so, and ship_dir stores it in the manifest,
    # where eval_benchmark, probe demo and probe reconstruct read it.
    deploy: DeploySettings = field(default_factory=lambda: DeploySettings(
        mirror_average=True, smooth_half_life_s=0.5, precision="fp32", contact_threshold=0.5))
    resume: bool = False
    # Also checkpoint every this many training steps inside an epoch (0: at epoch ends only), so
    # that a killed run loses minutes, not an epoch; resume=true then continues mid-epoch and
    # samples exactly what the uninterrupted run would have.
    checkpoint_every_steps: int = constrained(0, ge=0)
    torch_threads: int = constrained(2, ge=1)
    # Where the model trains: "cpu", or "cuda" (the current GPU; CUDA_VISIBLE_DEVICES picks it).
    # Refused at launch on a machine without CUDA (probe.devices); checkpoints load on either.
    device: str = constrained("cpu", choices=DEVICES)
    ship_dir: str = ""


def mode_weights(modes: torch.Tensor, oversampling: dict[str, float]) -> torch.Tensor | None:
    """(N,) sampling weights of trajectories with contact-mode indices ``modes``, or None (uniform)."""
    unknown = sorted(set(oversampling) - set(CONTACT_MODES))
    if unknown:
        raise ValueError(f"mode_oversampling: unknown contact mode(s) {unknown}; known: {list(CONTACT_MODES)}")
    bad = {m: f for m, f in oversampling.items() if not f >= 0}
    if bad:
        raise ValueError(f"mode_oversampling: weights must be >= 0, got {bad}")
    if not oversampling:
        return None
    factor = torch.ones(len(CONTACT_MODES), dtype=torch.float64)
    for mode, f in oversampling.items():
        factor[CONTACT_MODES.index(mode)] = f
    return factor[modes.long()]


def _dataset_dirs(dataset_dir: str | list[str]) -> list[str]:
    dirs = [dataset_dir] if isinstance(dataset_dir, str) else list(dataset_dir)
    if not dirs:
        raise ValueError("dataset_dir: name at least one dataset directory")
    return dirs


def _manifest_hash(dirs: list[str]) -> str:
    """SHA-256 (16 hex digits) of the manifest, or of the list of manifests of several directories."""
    manifests = [read_manifest(d) for d in dirs]
    data = manifests[0] if len(manifests) == 1 else manifests
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _selection_hash(ds: TrajectoryDataset) -> str:
    """SHA-256 (16 hex digits) of which trajectories ``ds`` holds (source dataset, episode)."""
    episode = ds.meta.get("episode").numpy().astype(np.int64)
    source = ds.meta.get("source").numpy().astype(np.int64) if "source" in ds.meta.keys() else np.zeros_like(episode)
    return hashlib.sha256(np.stack([source, episode]).tobytes()).hexdigest()[:16]


def make_lr_scheduler(optim: torch.optim.Optimizer, cfg: Config, total_steps: int):
    """The learning-rate schedule named by ``cfg.lr_schedule`` (see :class:`Config`)."""
    if cfg.lr_schedule == "plateau":
        return torch.optim.lr_scheduler.ReduceLROnPlateau(optim, factor=cfg.plateau_factor, patience=cfg.plateau_patience)
    if cfg.lr_schedule != "cosine":
        raise ValueError(f"lr_schedule must be 'plateau' or 'cosine', got {cfg.lr_schedule!r}")
    if not 0.0 <= cfg.lr_min <= cfg.lr:
        raise ValueError(f"lr_min must be in [0, lr={cfg.lr}], got {cfg.lr_min}")
    warmup, floor = max(0, cfg.lr_warmup_steps), cfg.lr_min / cfg.lr

    def factor(step: int) -> float:  # multiplies cfg.lr
        if step < warmup:
            return (step + 1) / warmup
        progress = min(1.0, (step - warmup) / max(1, total_steps - warmup))
        return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))

    return torch.optim.lr_scheduler.LambdaLR(optim, factor)


@torch.no_grad()
def loss_terms(losses) -> list[str]:
    """The ``loss_*`` entries of an ORMLoss output, which the objective sums."""
    return [k for k in losses.keys() if k.startswith("loss_")]


#: ``validate(orm, loss_fn, batches, max_len, deploy) -> dict``: what scores each epoch.
Validator = Callable[..., dict]


def crop(batch, max_len: int):
    """The first ``max_len`` steps of a batch [B, T] (whole trajectories from their start)."""
    return batch[:, :max_len] if batch.shape[1] > max_len else batch


def device_of(module: torch.nn.Module) -> torch.device:
    """The device of ``module``'s parameters (the CPU for one without any)."""
    return next((p.device for p in module.parameters()), torch.device("cpu"))


def on_device(batch, device: torch.device):
    """``batch`` on ``device``: itself on the CPU (where batches are sampled), a copy elsewhere."""
    return batch if device.type == "cpu" else batch.to(device)


class LossAverage:
    """The loss terms of :class:`~probe.orm.ORMLoss` averaged over trajectories, batch by batch."""

    def __init__(self, loss_fn):
        self.loss_fn, self.sums, self.n = loss_fn, {}, 0

    @torch.no_grad()
    def add(self, batch) -> None:
        out, n = self.loss_fn(batch), batch.shape[0]
        self.n += n
        for k in loss_terms(out):
            self.sums[k] = self.sums.get(k, 0.0) + n * float(out[k])

    def result(self) -> dict:
        res = {k: v / max(self.n, 1) for k, v in self.sums.items()}
        res["loss"] = sum(res.values())
        return res


def validation_loss(orm, loss_fn, batches, max_len: int, deploy=None) -> dict:
    """The loss terms over ``batches`` (on the CPU; each is moved to ``orm``'s device), weighted by
    trajectories, and their sum ``loss``."""
    orm.eval()
    avg = LossAverage(loss_fn)
    device = device_of(orm)
    for batch in batches:
        avg.add(on_device(crop(batch, max_len), device))
    orm.train()
    return avg.result()


def _val_data(cfg: Config, val_rb, val_ds):
    """Validation batches: ``val_batches`` sampled ones, or (0) the whole split once, by length."""
    if cfg.val_batches:
        return (val_rb.sample() for _ in range(cfg.val_batches))
    return val_ds.batches(cfg.batch_size, cfg.max_len)


def train_transform(cfg: Config) -> Compose | None:
    """The training split's augmentation: reflection (``mirror_prob``), shift (``shift_x``), then
    sensor degradation (``sensor_realism``, on the reflected and shifted inputs)."""
    parts = ([MirrorCorridor(cfg.mirror_prob)] if cfg.mirror_prob > 0 else []) + (
        [ShiftCorridor(cfg.shift_x)] if cfg.shift_x > 0 else [])
    parts += [SensorRealism(cfg.sensor_realism, prob=cfg.sensor_realism_prob)] if cfg.sensor_realism is not None else []
    return Compose(*parts) if parts else None


def warn_slow_autocast(cfg: Config) -> None:
    """Warns when ``orm.autocast_dtype`` is bfloat16 on a CPU that emulates it (AVX2 only)."""
    if cfg.device == "cpu" and cfg.orm.autocast_dtype == "bfloat16" and not native_bf16_ok():
        warnings.warn(f"orm.autocast_dtype: bfloat16 on a CPU without native bfloat16 "
                      f"({torch.backends.cpu.get_cpu_capability()}): a training step runs ~10x slower than "
                      "float32 here; set orm.autocast_dtype=null", RuntimeWarning, stacklevel=2)


def train(cfg: Config, validate: Validator | None = None) -> None:
    """Trains (and resumes, and ships) the ORM of ``cfg``.

    ``validate``: scores the model on the validation split after each epoch
    (``validate(orm, loss_fn, batches, max_len, deploy) -> dict`` of figures, ``loss`` among them;
    the batches are on the CPU, the model on ``cfg.device``);
    the ``train_orm`` recipe passes :func:`probe.eval.validation.validate`, which scores as Table I
    does. None: the validation loss terms only (:func:`validation_loss`).
    """
    device = resolve_device(cfg.device)  # first: a GPU config on a machine without one stops here
    validate = validate or validation_loss
    warn_slow_autocast(cfg)
    torch.set_num_threads(cfg.torch_threads)
    seed_everything(cfg.seed)
    os.makedirs(cfg.output_dir, exist_ok=True)
    dirs = _dataset_dirs(cfg.dataset_dir)
    selection = None if cfg.selection == "all" else cfg.selection
    ds = TrajectoryDataset.concat([TrajectoryDataset(d, selection=selection) for d in dirs])
    train_ds, val_ds = ds.split(val_fraction=cfg.val_fraction, seed=cfg.seed)
    if len(train_ds) == 0 or len(val_ds) == 0:
        raise ValueError(f"{', '.join(dirs)}: {len(train_ds)} training and {len(val_ds)} validation trajectories; "
                         "need at least one of each (collect more, or change val_fraction)")
    train_rb = train_ds.replay_buffer(batch_size=cfg.batch_size,
                                      weights=mode_weights(train_ds.meta["mode"], cfg.mode_oversampling),
                                      group_by_length=cfg.length_grouping,
                                      transform=train_transform(cfg))
    val_rb = val_ds.replay_buffer(batch_size=cfg.batch_size)
    if abs(float(ds.header["frame_dt"]) * RATE_HZ - 1.0) > 1e-6:
        raise ValueError(f"{cfg.dataset_dir}: frames every {ds.header['frame_dt']} s; the ORM runs at {RATE_HZ:g} Hz")
    orm = ORM(cfg.orm)
    if cfg.init_from:
        orm.load_state_dict(load_orm_checkpoint(cfg.init_from, cfg.orm, deepen=cfg.init_deepen).state_dict())
    orm.to(device)
    loss_fn = ORMLoss(orm, **asdict(cfg.loss)).to(device)
    optim = torch.optim.Adam(orm.parameters(), lr=cfg.lr)
    steps_per_epoch = cfg.steps_per_epoch or max(1, len(train_ds) // cfg.batch_size)
    sched = make_lr_scheduler(optim, cfg, total_steps=cfg.epochs * steps_per_epoch)
    sched_per_step = cfg.lr_schedule == "cosine"  # else once per epoch, on the validation loss
    ckpt = os.path.join(cfg.output_dir, "checkpoint.pt")
    arch = {"orm": cfg.orm.to_dict()}
    if cfg.checkpoint_every_steps < 0:
        raise ValueError(f"checkpoint_every_steps must be >= 0, got {cfg.checkpoint_every_steps}")
    epoch, step, wall, best, val, val_init = 0, 0, 0.0, float("inf"), {}, None
    step_in_epoch, epoch_tokens, epoch_s = 0, 0.0, 0.0
    if cfg.resume and os.path.exists(ckpt):
        ck = load_checkpoint(ckpt, "orm_train")
        # Compared as ORMConfigs, so that a run saved with a since-removed field at its unused value resumes.
        try:
            saved_orm = ORMConfig.from_dict(ck.get("config", {}).get("orm", {}))
        except (ValueError, TypeError) as err:
            raise CheckpointError(f"{ckpt}: config 'orm': {err}") from None
        if saved_orm != cfg.orm:
            raise CheckpointError(f"{ckpt}: config 'orm' is {saved_orm.to_dict()!r} in the checkpoint, {arch['orm']!r} expected")
        # The sampler's state indexes this dataset: resuming on other data (a regeneration that
        # came out different, another collection) would train on what the run never meant to.
        saved_data, data_hash = ck["meta"].get("dataset_manifest_sha256"), _manifest_hash(dirs)
        if saved_data is not None and saved_data != data_hash:
            raise CheckpointError(f"{ckpt}: trained on the dataset with manifest hash {saved_data}, but "
                                  f"dataset_dir {cfg.dataset_dir!r} hashes {data_hash}; regenerate it with the "
                                  "collect config and seed the run names, or start a new output_dir")
        saved_sel, sel_hash = ck["meta"].get("dataset_selection_sha256"), _selection_hash(ds)
        if saved_sel is not None and saved_sel != sel_hash:
            raise CheckpointError(f"{ckpt}: trained on another selection of {cfg.dataset_dir!r} (selection "
                                  f"{cfg.selection!r} now picks other trajectories: a re-curation?); curate as the "
                                  "run did, or start a new output_dir")
        orm.load_state_dict(ck["state"]["orm"])
        optim.load_state_dict(ck["state"]["optim"])  # moves the saved state to the parameters' device
        sched.load_state_dict(ck["state"]["sched"])
        set_rng_state(ck["state"]["rng"])
        set_cuda_rng_state(device, ck["state"])
        if "sampler" in ck["state"]:
            train_rb.sampler.load_state_dict(ck["state"]["sampler"])
        epoch, step, wall, best = (ck["meta"][k] for k in ("epoch", "step", "wall_s", "best_val"))
        step_in_epoch, epoch_tokens, epoch_s = (ck["meta"].get(k, 0) for k in ("step_in_epoch", "epoch_tokens", "epoch_s"))
        val = ck["meta"].get("validation", {})
        val_init = ck["meta"].get("validation_init")
        where = f", step {step_in_epoch} of epoch {epoch + 1}" if step_in_epoch else ""
        print(f"resumed from {ckpt} after epoch {epoch}{where}")
    logger = CSVLogger(exp_name="log", log_dir=cfg.output_dir)
    manifest = {"recipe": "train_orm", "config": asdict(cfg), "git_commit": git_commit(), "seed": cfg.seed,
                "dataset_manifest_sha256": _manifest_hash(dirs), "dataset_selection_sha256": _selection_hash(ds),
                "dataset_dir": cfg.dataset_dir,
                "n_train": len(train_ds), "n_val": len(val_ds)}
    if cfg.init_from:  # the starting weights by content: the path may be overwritten by a later ship
        manifest["init_from_sha256"] = file_sha256(cfg.init_from)
    t0 = time.time() - wall

    def past_wall() -> bool:
        return bool(cfg.max_wall_minutes) and time.time() - t0 >= 60.0 * cfg.max_wall_minutes

    def save_train_state(position: dict) -> dict:
        """Writes checkpoint.pt at ``position`` (epochs done, and the step inside the next one);
        returns its meta."""
        state = {"orm": to_cpu(orm.state_dict()), "optim": to_cpu(optim.state_dict()), "sched": sched.state_dict(),
                 "rng": rng_state(), **cuda_rng_state(device), "sampler": train_rb.sampler.state_dict()}
        meta = {**position, "step": step, "wall_s": time.time() - t0, "best_val": best, "validation": val, **manifest}
        save_checkpoint(ckpt, "orm_train", arch, state, meta)
        return meta

    if cfg.init_from and epoch == 0:
        # The starting weights on this run's validation split: the fine-tune's gain, measured on
        # the same trajectories and metric as every epoch after it.
        val_init = validate(orm, loss_fn, _val_data(cfg, val_rb, val_ds), cfg.max_len, cfg.deploy)
        for k, v in val_init.items():
            logger.log_scalar(f"val/{k}", v, step=0)
        print("init_from: " + ", ".join(f"{k}={v:.4g}" for k, v in val_init.items()))
    if val_init is not None:
        manifest["validation_init"] = val_init
    epochs_done = epoch
    # A resumed run whose last epoch already ended past max_wall_minutes trains no further
    # (it still writes metrics and ships): the limit is the run's, not the invocation's.
    spent = epoch > 0 and step_in_epoch == 0 and past_wall()
    if spent:
        print(f"max_wall_minutes={cfg.max_wall_minutes} already reached after epoch {epoch}: no further epochs")
    for epoch in range(epoch, epoch if spent else cfg.epochs):
        bar = tqdm(range(step_in_epoch, steps_per_epoch), initial=step_in_epoch, total=steps_per_epoch,
                   desc=f"train_orm epoch {epoch + 1}/{cfg.epochs}", dynamic_ncols=True)
        tokens = epoch_tokens
        t_epoch = time.time() - epoch_s
        for i in bar:
            batch = on_device(crop(train_rb.sample(), cfg.max_len), device)
            out = loss_fn(batch)
            loss = sum(out[k] for k in loss_terms(out))
            optim.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(orm.parameters(), cfg.grad_clip)
            optim.step()
            if sched_per_step:
                sched.step()
            step += 1
            tokens = tokens + batch["mask"].sum()  # a tensor: no sync per step
            if step % 10 == 0:
                loss_value = float(loss.detach())
                logger.log_scalar("train/loss", loss_value, step=step)
                bar.set_postfix(loss=f"{loss_value:.4f}")
            if cfg.checkpoint_every_steps and (i + 1) % cfg.checkpoint_every_steps == 0 and i + 1 < steps_per_epoch:
                save_train_state({"epoch": epoch, "step_in_epoch": i + 1, "epoch_tokens": float(tokens),
                                  "epoch_s": time.time() - t_epoch})
        step_in_epoch, epoch_tokens, epoch_s = 0, 0.0, 0.0
        val = validate(orm, loss_fn, _val_data(cfg, val_rb, val_ds), cfg.max_len, cfg.deploy)
        if not sched_per_step:
            sched.step(val["loss"])
        val["tokens_per_s"] = float(tokens) / max(1e-6, time.time() - t_epoch)
        val["lr"] = optim.param_groups[0]["lr"]
        for k, v in val.items():
            logger.log_scalar(f"val/{k}", v, step=step)
        print(f"epoch {epoch + 1}: " + ", ".join(f"{k}={v:.4g}" for k, v in val.items()))
        best = min(best, val["loss"])
        epochs_done = epoch + 1
        meta = save_train_state({"epoch": epochs_done})
        # The model with the settings it is validated under, so evaluating this file runs what was scored.
        save_orm_checkpoint(os.path.join(cfg.output_dir, "orm.pt"), orm, extra={**meta, "deploy": cfg.deploy.to_dict()})
        if past_wall() and epochs_done < cfg.epochs:
            print(f"stopping after epoch {epochs_done} of {cfg.epochs}: max_wall_minutes={cfg.max_wall_minutes} reached")
            break
    metrics = {"epochs": epochs_done, "epochs_configured": cfg.epochs, "wall_s": time.time() - t0, "validation": val}
    atomic_write_json(os.path.join(cfg.output_dir, "metrics.json"), metrics)
    if cfg.ship_dir:
        os.makedirs(cfg.ship_dir, exist_ok=True)
        extra = {**manifest, "epochs": epochs_done, "wall_s": metrics["wall_s"], "validation": val,
                 "deploy": cfg.deploy.to_dict()}
        save_orm_checkpoint(os.path.join(cfg.ship_dir, "orm.pt"), orm, extra=extra)
        atomic_write_json(os.path.join(cfg.ship_dir, "manifest.json"), extra, default=str)
        print(f"shipped {cfg.ship_dir}/orm.pt")
