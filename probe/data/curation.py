"""Contact modes of trajectories and the paper's pruning by contact-mode frequency (§IV-C).

Per trajectory and present obstacle slot, from the recorded labels:

* *touched*: the slot's ``("obstacles", "touched")`` label was set at some frame (any cause:
  robot force, box-box force, or the box moving; ``probe.envs.labels``);
* *direct*: the robot pushed it, i.e. the planar robot-box force exceeded the label threshold
  at some control step (``("obstacles", "direct")``, OR-ed over the steps between frames);
* *indirect*: touched but never directly — reached only through another box.

The modes partition all trajectories: the rules below are mutually exclusive and whatever none
of them matches is ``other`` (M = movable slots, S = static slots; "touched M" = the touched
movable slots, etc.):

==========================  ================================================================
``none``                    nothing touched
``direct_movable``          touched M ≠ ∅, all directly; no static touched
``direct_static``           exactly one static touched, directly; no movable touched
``multi_static``            two or more statics touched, all directly; no movable touched
``movable_indirect_static`` touched M ≠ ∅, all directly; touched S ≠ ∅, none directly (the
                            movable box was pushed into the static one(s))
``movable_direct_static``   touched M ≠ ∅, all directly; at least one static touched directly
                            (the robot met both kinds; other statics may be indirect)
``other``                   anything else: some movable touched without a direct push (e.g. it
                            slid or was hit by a push of the base) — label artefacts, pruned by
                            default
==========================  ================================================================

:func:`balance` keeps the largest subset whose mode frequencies match the targets, drawing the
kept trajectories at random (seeded) within each mode; :func:`format_report` prints the
histograms per difficulty and per policy before and after, and the policies' shares.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
import torch

from probe.seeding import derive_seeds

__all__ = ["CONTACT_MODES", "contact_mode", "balance", "curation_report", "format_report", "STREAM_CURATION"]

CONTACT_MODES = ("none", "direct_movable", "direct_static", "multi_static", "movable_indirect_static",
                 "movable_direct_static", "other")
STREAM_CURATION = 40  # derive_seeds stream of the balancing draw


def _np(x):
    return x.cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def contact_mode(touched, direct, static, present=None):
    """Mode index into :data:`CONTACT_MODES` per trajectory.

    Args:
        touched, direct: (..., S) bool, slot touched / directly touched at some frame.
        static: (..., S) bool, slot holds a static box.
        present: (..., S) bool or None (all present); absent slots are ignored.

    Returns:
        (...,) int64 (a torch tensor if ``touched`` is one).
    """
    is_torch = isinstance(touched, torch.Tensor)
    t, d, s = _np(touched).astype(bool), _np(direct).astype(bool), _np(static).astype(bool)
    if present is not None:
        p = _np(present).astype(bool)
        t, d = t & p, d & p
    d = d & t  # a direct touch is a touch (guards inputs that were OR-ed over different steps)
    mov, sta = ~s, s
    tm, ts = (t & mov).any(-1), (t & sta)
    n_ts = ts.sum(-1)
    m_all_direct = ~(t & mov & ~d).any(-1)  # every touched movable was pushed by the robot
    s_all_direct = ~(ts & ~d).any(-1)
    s_any_direct = (ts & d).any(-1)
    mode = np.full(t.shape[:-1], CONTACT_MODES.index("other"), dtype=np.int64)
    # Mutually exclusive rules (on tm, n_ts and s_any_direct); unmatched rows stay "other".
    rules = [
        ("movable_direct_static", tm & m_all_direct & s_any_direct),
        ("movable_indirect_static", tm & m_all_direct & (n_ts > 0) & ~s_any_direct),
        ("multi_static", ~tm & (n_ts >= 2) & s_all_direct),
        ("direct_static", ~tm & (n_ts == 1) & s_all_direct),
        ("direct_movable", tm & m_all_direct & (n_ts == 0)),
        ("none", ~t.any(-1)),
    ]
    for name, cond in rules:
        mode = np.where(cond, CONTACT_MODES.index(name), mode)
    return torch.as_tensor(mode) if is_torch else mode


def _normalise(targets: Mapping[str, float], where: str) -> dict[str, float]:
    unknown = sorted(set(targets) - set(CONTACT_MODES))
    if unknown:
        raise ValueError(f"{where}: unknown contact mode(s) {unknown}; known: {list(CONTACT_MODES)}")
    bad = {k: v for k, v in targets.items() if not (v >= 0 and np.isfinite(v))}
    if bad:
        raise ValueError(f"{where}: target weights must be finite and >= 0, got {bad}")
    total = float(sum(targets.values()))
    if total <= 0:
        raise ValueError(f"{where}: at least one target weight must be > 0")
    return {m: targets.get(m, 0.0) / total for m in CONTACT_MODES}


def balance(modes, targets: Mapping[str, float], seed: int, where: str = "curation.targets"):
    """Rows to keep so that mode frequencies match ``targets`` (weights, normalised).

    Modes absent from ``targets`` get weight 0 (pruned). A targeted mode with no trajectory at all
    cannot be matched: it is left out and the others renormalised (:func:`curation_report` lists
    it). With K the largest total such that every kept mode m has ``target_m · K`` trajectories
    available, mode m keeps ``floor(target_m · K)``, drawn uniformly without replacement.

    Args:
        modes: (N,) int mode indices.
        targets: {mode name: weight}.
        seed: root seed (the draw uses ``derive_seeds(seed, 1, STREAM_CURATION)``).

    Returns:
        (kept rows (n,) int64 sorted, {mode: normalised target actually used}).
    """
    modes = _np(modes).astype(np.int64)
    w = _normalise(targets, where)
    counts = np.bincount(modes, minlength=len(CONTACT_MODES))
    usable = {m: t for m, t in w.items() if t > 0 and counts[CONTACT_MODES.index(m)] > 0}
    if not usable:
        return np.zeros(0, np.int64), {}
    total = sum(usable.values())
    used = {m: t / total for m, t in usable.items()}
    k = min(counts[CONTACT_MODES.index(m)] / t for m, t in used.items())
    rng = np.random.default_rng(int(derive_seeds(seed, 1, stream=STREAM_CURATION)[0]))
    keep = []
    for m, t in used.items():
        rows = np.flatnonzero(modes == CONTACT_MODES.index(m))
        # The small epsilon keeps exact products (e.g. 0.5 * 8) from flooring one short.
        n = min(len(rows), int(np.floor(t * k + 1e-9)))
        keep.append(rng.choice(rows, size=n, replace=False))
    return np.sort(np.concatenate(keep)).astype(np.int64), used


def _hist(modes, groups, names) -> dict[str, dict[str, int]]:
    out = {}
    for g, name in enumerate(names):
        sel = modes[groups == g]
        out[name] = {m: int((sel == i).sum()) for i, m in enumerate(CONTACT_MODES)}
    return out


def curation_report(modes, difficulty, policy, kept, difficulty_names: Sequence[str],
                    policy_names: Sequence[str], targets_used: Mapping[str, float],
                    targets: Mapping[str, float], n_dropped_blowups: int = 0) -> dict:
    """Histograms (per difficulty, per policy) before and after keeping rows ``kept``; JSON-able."""
    modes, difficulty, policy = _np(modes), _np(difficulty), _np(policy)
    kept = _np(kept).astype(np.int64)
    report = {"n_before": int(len(modes)), "n_after": int(len(kept)), "dropped_blowups": int(n_dropped_blowups),
              "targets": dict(targets), "targets_used": dict(targets_used),
              "unavailable": sorted(m for m, t in targets.items() if t > 0 and m not in targets_used)}
    for tag, rows in (("before", np.arange(len(modes))), ("after", kept)):
        m, d, p = modes[rows], difficulty[rows], policy[rows]
        report[tag] = {
            "total": {name: int((m == i).sum()) for i, name in enumerate(CONTACT_MODES)},
            "per_difficulty": _hist(m, d, difficulty_names),
            "per_policy": _hist(m, p, policy_names),
            "policy_share": {name: (float((p == i).mean()) if len(p) else 0.0) for i, name in enumerate(policy_names)},
        }
    return report


def format_report(report: dict) -> str:
    """The report of :func:`curation_report` as text tables."""
    lines = []
    modes = list(CONTACT_MODES)
    width = max(len(m) for m in modes) + 2

    def table(title, hist):
        cols = list(hist)
        lines.append(title)
        lines.append("  " + "mode".ljust(width) + "".join(c[:12].rjust(13) for c in cols))
        for m in modes:
            lines.append("  " + m.ljust(width) + "".join(str(hist[c][m]).rjust(13) for c in cols))

    for tag in ("before", "after"):
        r = report[tag]
        n = report["n_" + tag]
        lines.append(f"== contact modes {tag} curation: {n} trajectories")
        table("per difficulty", r["per_difficulty"])
        table("per policy", r["per_policy"])
        tot = r["total"]
        lines.append("  total: " + ", ".join(f"{m} {tot[m]} ({tot[m] / n:.1%})" if n else f"{m} 0" for m in modes))
        lines.append("  policy share: " + ", ".join(f"{k} {v:.1%}" for k, v in r["policy_share"].items()))
    lines.append("targets used: " + ", ".join(f"{m} {t:.1%}" for m, t in report["targets_used"].items()))
    if report["unavailable"]:
        lines.append(f"targeted but never collected (left out): {report['unavailable']}")
    lines.append(f"dropped physics blow-ups: {report['dropped_blowups']}")
    return "\n".join(lines)
