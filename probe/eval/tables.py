"""Table I of the paper: per-category, per-obstacle-type means of the final-step metrics.

Rows (paper order): Easy Movable, Easy Static, Medium Movable, Medium Static, Hard Movable,
Hard Static 1, Hard Static 2; columns IoU, x, y, θ, shape (see :mod:`probe.eval.metrics`
for units and conventions) and n, the number of obstacles averaged.

A *record* is one contacted obstacle of one scene: a mapping with keys ``category``
("Easy" | "Medium" | "Hard"), ``type`` ("Movable" | "Static" | "Static k" in Hard),
``iou``, ``x``, ``y``, ``theta``, ``shape`` (floats; None or NaN = missing, skipped).
Extra keys are ignored. :func:`records_from_final` builds records from
:class:`~probe.eval.metrics.FinalMetrics`, and :func:`static_type_labels` gives the types.

Statistics: mean over the records of a row and a two-sided confidence interval, reported as
its half-width, ``q · s / √n`` with s the sample standard deviation (ddof 1) and q the
Student-t quantile with n − 1 degrees of freedom (``ci="t"``, default: exact for the small
rows a short evaluation produces, the normal value for large n) or the normal quantile
(``ci="normal"``). A row with n < 2 has no interval (NaN).

θ of static obstacles is left out ("–") by default, as in the paper, whose static boxes
never rotate; ``static_theta=True`` keeps it.
"""
from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from statistics import NormalDist

import numpy as np

from probe.eval.metrics import METRIC_NAMES, FinalMetrics

__all__ = [
    "CATEGORIES",
    "TABLE_ROWS",
    "TABLE_KEYS",
    "PAPER_TABLE_I",
    "student_t_quantile",
    "mean_ci",
    "static_type_labels",
    "scene_row_labels",
    "records_from_final",
    "RowSummary",
    "summarise",
    "metrics_table",
    "table_markdown",
    "table_csv",
    "write_tables",
    "PAIR_KEYS",
    "paired_deltas",
    "paired_markdown",
]

CATEGORIES = ("Easy", "Medium", "Hard")
TABLE_ROWS = (
    ("Easy", "Movable"), ("Easy", "Static"),
    ("Medium", "Movable"), ("Medium", "Static"),
    ("Hard", "Movable"), ("Hard", "Static 1"), ("Hard", "Static 2"),
)
#: Keys of each row of :func:`metrics_table` (the ``table`` of metrics.json).
TABLE_KEYS = ("category", "type") + METRIC_NAMES + ("n",)


def _paper(iou, x, y, theta, shape):
    return {"iou": iou, "x": x, "y": y, "theta": theta, "shape": shape}


#: Table I of the paper (simulation, 1000 trials per category); None = not reported.
PAPER_TABLE_I = {
    ("Easy", "Movable"): _paper(0.473, 0.135, 0.101, 0.198, 0.183),
    ("Easy", "Static"): _paper(0.501, 0.087, 0.104, None, 0.172),
    ("Medium", "Movable"): _paper(0.496, 0.115, 0.095, 0.201, 0.162),
    ("Medium", "Static"): _paper(0.331, 0.430, 0.169, None, 0.186),
    ("Hard", "Movable"): _paper(0.481, 0.128, 0.108, 0.214, 0.172),
    ("Hard", "Static 1"): _paper(0.432, 0.091, 0.138, None, 0.117),
    ("Hard", "Static 2"): _paper(0.404, 0.094, 0.151, None, 0.120),
}

_HEADERS = {"iou": "IoU ↑", "x": "x ↓", "y": "y ↓", "theta": "θ ↓", "shape": "Shape ↓"}
_NUMBERED_STATIC = re.compile(r"Static ([1-9][0-9]*)")


# --------------------------------------------------------------------------- statistics
def _t_central_mass(t: float, dof: int) -> float:
    """P(|T| < t) for Student's t with integer ``dof`` (Abramowitz & Stegun 26.7.3-4)."""
    th = math.atan(t / math.sqrt(dof))
    s, c2 = math.sin(th), math.cos(th) ** 2
    if dof == 1:
        return 2.0 * th / math.pi
    if dof % 2 == 0:
        j = np.arange(1, dof // 2)
        series = 1.0 + np.cumprod((2 * j - 1) / (2 * j) * c2).sum()
        return s * series
    j = np.arange(1, (dof - 1) // 2)
    series = 1.0 + np.cumprod((2 * j) / (2 * j + 1) * c2).sum()
    return 2.0 / math.pi * (th + s * math.sqrt(c2) * series)


def student_t_quantile(p: float, dof: int) -> float:
    """The ``p``-quantile of Student's t with ``dof`` degrees of freedom (integer ≥ 1).

    Exact series CDF inverted by bisection (no SciPy); the normal quantile beyond 10⁶ dof,
    where the two agree to < 1e-6.
    """
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must lie in (0, 1), got {p!r}")
    if not (isinstance(dof, (int, np.integer)) and dof >= 1):
        raise ValueError(f"dof must be a positive integer, got {dof!r}")
    if p < 0.5:
        return -student_t_quantile(1.0 - p, dof)
    if dof > 10**6:
        return NormalDist().inv_cdf(p)
    target = 2.0 * p - 1.0
    lo, hi = 0.0, 2.0
    while _t_central_mass(hi, int(dof)) < target:
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _t_central_mass(mid, int(dof)) < target:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12 * max(1.0, hi):
            break
    return 0.5 * (lo + hi)


def mean_ci(values, confidence: float = 0.95, ci: str = "t") -> tuple[float, float, int]:
    """Mean, CI half-width and count of the finite entries of ``values`` (any shape).

    ``ci``: "t" (Student t, n − 1 dof) or "normal". Mean is NaN for n = 0, the half-width
    NaN for n < 2.
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    if ci not in ("t", "normal"):
        raise ValueError(f"ci must be 't' or 'normal', got {ci!r}")
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[np.isfinite(v)]
    n = int(v.size)
    if n == 0:
        return math.nan, math.nan, 0
    mean = float(v.mean())
    if n < 2:
        return mean, math.nan, n
    p = 0.5 * (1.0 + confidence)
    q = student_t_quantile(p, n - 1) if ci == "t" else NormalDist().inv_cdf(p)
    return mean, float(q * v.std(ddof=1) / math.sqrt(n)), n


# --------------------------------------------------------------------------- records
def static_type_labels(is_static, x, *, category: str, present=None) -> np.ndarray:
    """Table I type of each obstacle: ``(..., N)`` bool/float → ``(..., N)`` str (object).

    ``is_static``: ``(..., N)`` bool; ``x``: ``(..., N)`` ground-truth x (m) along the corridor
    at spawn; ``present``: optional ``(..., N)`` bool (absent obstacles get "").
    Easy/Medium: "Movable" / "Static". Hard: "Movable" / "Static k", statics numbered by
    increasing x, i.e. in the order the robot meets them walking from its start (x = 0)
    towards the goal (x > K); ties go to the lower obstacle index. The x order is a property
    of the scene alone, so the same box lands in the same row whichever policy or model is
    evaluated; the order of first contact would depend on the behaviour being measured and
    is undefined for a static box the robot never reaches.
    """
    if category not in CATEGORIES:
        raise ValueError(f"category must be one of {CATEGORIES}, got {category!r}")
    if hasattr(is_static, "detach"):
        is_static = is_static.detach().cpu().numpy()
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    if hasattr(present, "detach"):
        present = present.detach().cpu().numpy()
    is_static = np.asarray(is_static).astype(bool)
    x = np.asarray(x, dtype=np.float64)
    if x.shape != is_static.shape or x.ndim < 1:
        raise ValueError(f"x must have the shape of is_static {is_static.shape} (..., N), got {x.shape}")
    present = np.ones_like(is_static) if present is None else np.asarray(present).astype(bool)
    if present.shape != is_static.shape:
        raise ValueError(f"present must have the shape of is_static {is_static.shape}, got {present.shape}")
    ranked = is_static & present
    if category == "Hard" and not np.isfinite(x[ranked]).all():
        raise ValueError("x must be finite for every present static obstacle")
    labels = np.where(is_static, "Static", "Movable").astype(object)
    if category == "Hard":
        key = np.where(ranked, x, np.inf)                        # non-statics sort last
        order = np.argsort(key, axis=-1, kind="stable")
        rank = np.argsort(order, axis=-1, kind="stable") + 1     # 1-based position in x order
        numbered = np.char.add("Static ", rank.astype(str)).astype(object)
        labels = np.where(ranked, numbered, labels)
    labels[~present] = ""
    return labels


def scene_row_labels(present, static, x) -> np.ndarray:
    """Table I row of each obstacle of a batch of scenes: ``(B, N)`` → ``(B, N)`` str (object).

    The category follows from how many boxes a scene holds (Easy 1, Medium 2, Hard 3), the type
    from :func:`static_type_labels`; labels read ``"Hard Static 1"`` and the like, ``""`` for absent
    obstacles and scenes of no category (no box, or more than three).
    """
    present, static, x = (np.asarray(a.detach().cpu().numpy() if hasattr(a, "detach") else a) for a in (present, static, x))
    if not present.shape == static.shape == x.shape or present.ndim != 2:
        raise ValueError(f"present, static and x must all be (B, N), got {present.shape}, {static.shape}, {x.shape}")
    out = np.full(present.shape, "", dtype=object)
    for b, n_boxes in enumerate(present.astype(bool).sum(-1)):
        if 1 <= n_boxes <= len(CATEGORIES):
            category = CATEGORIES[n_boxes - 1]
            types = static_type_labels(static[b], np.where(present[b], x[b], 0.0), category=category, present=present[b])
            out[b] = np.where(types != "", np.char.add(category + " ", types.astype(str)).astype(object), "")
    return out


def records_from_final(final: FinalMetrics, category: str, types) -> list[dict]:
    """One record per valid obstacle of ``final`` (fields ``(..., N)``), for :func:`summarise`.

    ``types``: ``(..., N)`` str from :func:`static_type_labels` ("" skips an obstacle).
    Records also carry ``scene`` (flat index over the leading dims), ``obstacle`` (n),
    ``t_first`` and ``t_final`` (steps) for tracing a row back to its trajectories.
    """
    if category not in CATEGORIES:
        raise ValueError(f"category must be one of {CATEGORIES}, got {category!r}")
    types = np.asarray(types, dtype=object)
    if types.shape != final.valid.shape:
        raise ValueError(f"types must have shape {final.valid.shape} (..., N), got {types.shape}")
    N = final.valid.shape[-1]
    flat = {k: np.asarray(getattr(final, k)).reshape(-1) for k in METRIC_NAMES + ("t_first", "t_final")}
    keep = final.valid.reshape(-1) & (types.reshape(-1) != "")
    out = []
    for i in np.flatnonzero(keep):                       # one dict per record is the output format
        rec = {"category": category, "type": str(types.reshape(-1)[i]),
               "scene": int(i // N), "obstacle": int(i % N)}
        rec.update({k: float(flat[k][i]) for k in METRIC_NAMES})
        rec.update({k: int(flat[k][i]) for k in ("t_first", "t_final")})
        out.append(rec)
    return out


def _check_row(category, type_, i) -> None:
    if category not in CATEGORIES:
        raise ValueError(f"records[{i}]['category'] must be one of {CATEGORIES}, got {category!r}")
    if type_ == "Movable":
        return
    numbered = _NUMBERED_STATIC.fullmatch(str(type_)) is not None
    if category == "Hard" and not numbered:
        raise ValueError(f"records[{i}]['type'] must be 'Movable' or 'Static k' in Hard scenes "
                         f"(see static_type_labels), got {type_!r}")
    if category != "Hard" and type_ != "Static":
        raise ValueError(f"records[{i}]['type'] must be 'Movable' or 'Static' in {category} scenes, got {type_!r}")


def _row_order(row):
    category, type_ = row
    m = _NUMBERED_STATIC.fullmatch(type_)
    return CATEGORIES.index(category), 0 if type_ == "Movable" else 1, int(m.group(1)) if m else 0


# --------------------------------------------------------------------------- aggregation
@dataclass(frozen=True)
class RowSummary:
    """One row of Table I: ``mean``/``ci`` map each metric to a float (NaN = none) and
    ``paper`` to the paper's figure (None = not reported or not a paper row)."""

    category: str
    type: str
    n: int
    mean: dict
    ci: dict
    paper: dict
    confidence: float


def summarise(records: Iterable[Mapping], *, confidence: float = 0.95, ci: str = "t",
              static_theta: bool = False) -> list[RowSummary]:
    """Aggregates records into the rows of Table I (always all seven, in the paper's order).

    Rows beyond the paper's (e.g. "Static 3" in a Hard scene with three static boxes) follow
    them, so no record is dropped. ``n`` counts a row's records; each metric's mean and CI
    skip that metric's missing values.
    """
    groups: dict[tuple, list[Mapping]] = {row: [] for row in TABLE_ROWS}
    for i, rec in enumerate(records):
        if not isinstance(rec, Mapping):
            raise ValueError(f"records[{i}] must be a mapping, got {type(rec).__name__}")
        missing = {"category", "type"} - rec.keys()
        if missing:
            raise ValueError(f"records[{i}] lacks keys {sorted(missing)}")
        row = (rec["category"], rec["type"])
        _check_row(*row, i)
        groups.setdefault(row, []).append(rec)
    out = []
    for row in sorted(groups, key=_row_order):
        recs = groups[row]
        mean, half = {}, {}
        for m in METRIC_NAMES:
            if m == "theta" and row[1] != "Movable" and not static_theta:
                mean[m], half[m] = math.nan, math.nan
                continue
            vals = [np.nan if rec.get(m) is None else float(rec[m]) for rec in recs]
            mean[m], half[m], _ = mean_ci(vals, confidence, ci)
        paper = PAPER_TABLE_I.get(row, dict.fromkeys(METRIC_NAMES))
        out.append(RowSummary(row[0], row[1], len(recs), mean, half, dict(paper), confidence))
    return out


#: The fields that name one obstacle of one benchmark scene: records of two estimators with the
#: same values describe the same obstacle on the same rollout.
PAIR_KEYS = ("difficulty", "scene", "obstacle")


def paired_deltas(records: Iterable[Mapping], reference: Iterable[Mapping], *, confidence: float = 0.95,
                  keys: tuple[str, ...] = PAIR_KEYS) -> list[dict]:
    """Per Table I row, the paired difference ``records − reference`` on the obstacles both score.

    Two estimators scored on the same rollouts see the same obstacles, so their difference per
    obstacle removes the scenes' spread: its mean's CI is the one that says whether one estimator
    beats the other on a row (the rows' own CIs overlap long before that). Obstacles are matched
    on ``keys``; each row holds ``category``, ``type``, ``n`` (pairs), ``<metric>`` (mean
    difference; IoU up is better, the errors down) and ``<metric>_ci`` (half-width, Student t),
    θ left out for static rows as in :func:`summarise`.
    """
    def index(recs, what):
        out = {}
        for i, r in enumerate(recs):
            missing = set(keys) - r.keys()
            if missing:
                raise ValueError(f"{what}[{i}] lacks keys {sorted(missing)} to pair on")
            out[tuple(r[k] for k in keys)] = r
        return out

    ours, ref = index(list(records), "records"), index(list(reference), "reference")
    groups: dict[tuple, list[tuple[Mapping, Mapping]]] = {row: [] for row in TABLE_ROWS}
    for key in ours.keys() & ref.keys():
        a, b = ours[key], ref[key]
        if (a["category"], a["type"]) != (b["category"], b["type"]):
            raise ValueError(f"obstacle {dict(zip(keys, key))} is {a['category']} {a['type']} in records but "
                             f"{b['category']} {b['type']} in reference: not the same rollouts")
        groups.setdefault((a["category"], a["type"]), []).append((a, b))
    rows = []
    for row in sorted(groups, key=_row_order):
        pairs = groups[row]
        out = {"category": row[0], "type": row[1], "n": len(pairs)}
        for m in METRIC_NAMES:
            if m == "theta" and row[1] != "Movable":
                out[m] = out[f"{m}_ci"] = None
                continue
            d = [np.nan if a.get(m) is None or b.get(m) is None else float(a[m]) - float(b[m]) for a, b in pairs]
            mean, half, _ = mean_ci(d, confidence)
            out[m], out[f"{m}_ci"] = _num(mean), _num(half)
        rows.append(out)
    return rows


def paired_markdown(rows: Iterable[Mapping], name: str, reference: str, *, digits: int = 3) -> str:
    """A markdown table of :func:`paired_deltas`' rows: "Δ ± CI half-width" per metric."""
    head = "| Category | Type | ΔIoU ↑ | Δx ↓ | Δy ↓ | Δθ ↓ | ΔShape ↓ | n |"
    lines = [f"{name} − {reference}, paired on the same obstacles: mean difference ± 95 % CI half-width.",
             "", head, "|" + "---|" * 8]
    last = None
    for r in rows:
        cat = r["category"] if r["category"] != last else ""
        last = r["category"]
        cells = []
        for m in METRIC_NAMES:
            v, h = r[m], r[f"{m}_ci"]
            cells.append("–" if v is None else (f"{v:+.{digits}f}" if h is None else f"{v:+.{digits}f} ± {h:.{digits}f}"))
        lines.append(f"| {cat} | {r['type']} | " + " | ".join(cells) + f" | {r['n']} |")
    return "\n".join(lines) + "\n"


def _num(v) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def metrics_table(summary: Iterable[RowSummary], *, with_ci: bool = False) -> list[dict]:
    """The ``table`` of metrics.json: one dict per row with keys :data:`TABLE_KEYS`.

    Metric values are our means (None where missing, for JSON); ``with_ci`` adds
    ``<metric>_ci`` half-widths.
    """
    rows = []
    for r in summary:
        row = {"category": r.category, "type": r.type}
        row.update({m: _num(r.mean[m]) for m in METRIC_NAMES})
        row["n"] = int(r.n)
        if with_ci:
            row.update({f"{m}_ci": _num(r.ci[m]) for m in METRIC_NAMES})
        rows.append(row)
    return rows


def _cell(mean, half, paper, digits: int) -> str:
    ours = "–" if not math.isfinite(mean) else (
        f"{mean:.{digits}f}" if not math.isfinite(half) else f"{mean:.{digits}f} ± {half:.{digits}f}")
    return f"{ours} ({'–' if paper is None else f'{paper:.3f}'})"


def table_markdown(summary: Iterable[RowSummary], *, digits: int = 3) -> str:
    """Markdown Table I: each cell "ours ± CI half-width (paper)"; the category is written
    on the first row of its block, as the paper's multirow cells."""
    summary = list(summary)
    conf = summary[0].confidence if summary else 0.95
    lines = [
        f"Each cell: ours, mean ± {100 * conf:g} % CI half-width; paper Table I in parentheses "
        "(– = not reported). x, y, shape in m; θ in rad; n = obstacles averaged.",
        "",
        "| Category | Type | " + " | ".join(_HEADERS[m] for m in METRIC_NAMES) + " | n |",
        "|---|---|" + "---|" * len(METRIC_NAMES) + "---|",
    ]
    previous = None
    for r in summary:
        cat = r.category if r.category != previous else ""
        previous = r.category
        cells = [_cell(r.mean[m], r.ci[m], r.paper.get(m), digits) for m in METRIC_NAMES]
        lines.append(f"| {cat} | {r.type} | " + " | ".join(cells) + f" | {r.n} |")
    return "\n".join(lines) + "\n"


def table_csv(summary: Iterable[RowSummary]) -> str:
    """CSV Table I: category, type, n, then per metric ``<m>``, ``<m>_ci`` (half-width),
    ``<m>_paper``; empty where missing."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["category", "type", "n"] + [f"{m}{s}" for m in METRIC_NAMES for s in ("", "_ci", "_paper")])
    for r in summary:
        cells = []
        for m in METRIC_NAMES:
            cells += ["" if _num(v) is None else repr(float(v)) for v in (r.mean[m], r.ci[m], r.paper.get(m))]
        writer.writerow([r.category, r.type, r.n] + cells)
    return buf.getvalue()


def write_tables(summary: Iterable[RowSummary], *, markdown_path=None, csv_path=None) -> None:
    """Writes :func:`table_markdown` and/or :func:`table_csv` to the given paths (parents made)."""
    summary = list(summary)
    for path, render in ((markdown_path, table_markdown), (csv_path, table_csv)):
        if path is not None:
            path = Path(path)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(render(summary), encoding="utf-8")
