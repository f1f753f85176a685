"""Validation of an ORM in training, scored as Table I scores (the ``train_orm`` recipe's validator).

Each validation trajectory is an episode: the deployed estimator (:class:`probe.orm.Reconstructor`)
answers over it and :func:`probe.eval.scoring.score_episode` scores each touched obstacle at the end
of its contact window, exactly as ``eval_benchmark`` scores a scene.
"""
from __future__ import annotations

import numpy as np
import torch

from probe.eval.detection import summarise_detection
from probe.eval.scoring import score_episode
from probe.eval.tables import CATEGORIES, TABLE_ROWS
from probe.orm.reconstructor import DeploySettings, Estimate, Reconstructor
from probe.orm.training import LossAverage, crop, device_of, on_device

__all__ = ["validate"]


def validate(orm, loss_fn, batches, max_len: int, deploy: DeploySettings = DeploySettings()) -> dict:
    """Loss terms (weighted by trajectories) and Table I's metrics at t_final over ``batches`` of
    validation data, each trajectory scored as ``eval_benchmark`` scores an episode
    (:func:`probe.eval.scoring.score_episode`, through :class:`probe.orm.Reconstructor`).

    ``iou_final``, ``x_error_final``, ``y_error_final``: the plain model's answer;
    ``iou_final_mirrored``: mirror-averaged; ``iou_final_smoothed``: the estimator as deployed
    (``deploy``: what ``ship_dir`` stores with the model), and ``iou_smoothed_<row>`` the same per
    Table I row (``easy_movable`` … ``hard_static_2``, NaN for a row without obstacles), for
    choosing on validation by row. The deployed estimator as a detector
    (:mod:`probe.eval.detection`, at ``deploy.contact_threshold``): ``recall_<row>`` and
    ``recall_min`` over the rows, ``false_per_scene_<category>`` and ``false_per_scene_max``.

    The batches are on the CPU; the model runs them where ``orm`` is (``train_orm``'s ``device``)
    and is scored on the CPU.
    """
    orm.eval()
    device = device_of(orm)
    loss = LossAverage(loss_fn)
    looks = {"raw": Reconstructor(orm), "mirrored": Reconstructor(orm, DeploySettings(mirror_average=True)),
             "deployed": Reconstructor(orm, deploy)}
    records = {k: [] for k in looks}
    detected, scenes = [], []
    for batch in batches:
        batch = crop(batch, max_len)
        on = on_device(batch, device)
        loss.add(on)
        answers = {k: Estimate(*(e.cpu() for e in r.episode(on))) for k, r in looks.items()}
        ob = batch["obstacles"]
        lengths = batch["mask"].sum(-1).tolist()
        window = (ob["contact"].bool() & batch["mask"][..., None]).numpy()  # the label window (B, T, S)
        truth = torch.cat([ob["pose"], ob["size"]], -1).numpy()
        present, static = ob["present"][:, 0].numpy(), ob["static"][:, 0].numpy()
        for b, T in enumerate(lengths):
            n_boxes = int(present[b].sum())
            if not 1 <= n_boxes <= len(CATEGORIES):
                continue
            preds = {k: (a.boxes[b, :T].numpy(), a.static_logit[b, :T].numpy()) for k, a in answers.items()}
            d = answers["deployed"]
            preds["deployed"] += (d.contact_logit[b, :T].numpy(),)
            recs, info = score_episode(CATEGORIES[n_boxes - 1], window[b, :T], truth[b, :T], present[b], static[b],
                                       preds, thresholds={"deployed": deploy.contact_threshold})
            for k in looks:
                records[k].extend(recs[k])
            obs, scene = info["detection"]["deployed"]
            detected.extend(obs)
            scenes.append(scene)
    orm.train()
    res = loss.result()

    def mean(name: str, metric: str, row: tuple[str, str] | None = None) -> float:
        v = [r[metric] for r in records[name] if row is None or (r["category"], r["type"]) == row]
        return float(np.nanmean(v)) if v else float("nan")

    res.update({"iou_final": mean("raw", "iou"), "iou_final_mirrored": mean("mirrored", "iou"),
                "iou_final_smoothed": mean("deployed", "iou"), "x_error_final": mean("raw", "x"),
                "y_error_final": mean("raw", "y"), "n_obstacles": len(records["raw"])})
    if records["raw"]:
        for category, kind in TABLE_ROWS:
            key = f"iou_smoothed_{category}_{kind}".lower().replace(" ", "_")
            res[key] = mean("deployed", "iou", (category, kind))
        rows = summarise_detection(detected, scenes)
        recall = {f"recall_{r['category']}_{r['type']}".lower().replace(" ", "_"): r["recall"]
                  for r in rows if r["recall"] is not None}
        false = {f"false_per_scene_{r['category']}".lower(): r["false_per_scene"]
                 for r in rows if r["false_per_scene"] is not None}
        res.update(recall, **false, recall_min=min(recall.values(), default=float("nan")),
                   false_per_scene_max=max(false.values(), default=float("nan")))
    return res
