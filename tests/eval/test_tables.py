"""Table I aggregation and formatting of probe.eval.tables against hand-computed values."""
import csv
import io
import json
import math

import numpy as np
import pytest

from probe.eval import (
    PAPER_TABLE_I,
    TABLE_KEYS,
    TABLE_ROWS,
    mean_ci,
    metrics_at_final,
    metrics_table,
    records_from_final,
    static_type_labels,
    student_t_quantile,
    summarise,
    table_csv,
    table_markdown,
    write_tables,
)

# Student t 97.5 % quantile with 2 dof, closed form sqrt(2)·a / sqrt(1 − a²) with a = 0.95 (≈ 4.3027).
T975_2 = math.sqrt(2) * 0.95 / math.sqrt(1 - 0.95**2)


def test_t_quantile_matches_tabulated_values():
    assert student_t_quantile(0.975, 2) == pytest.approx(T975_2, rel=1e-10)
    assert student_t_quantile(0.975, 1) == pytest.approx(math.tan(math.pi * 0.475), rel=1e-10)  # Cauchy
    for dof, tab in [(5, 2.571), (10, 2.228), (30, 2.042), (100, 1.984)]:
        assert student_t_quantile(0.975, dof) == pytest.approx(tab, abs=5e-4)
    assert student_t_quantile(0.025, 10) == pytest.approx(-student_t_quantile(0.975, 10))
    assert student_t_quantile(0.975, 10**7) == pytest.approx(1.959964, abs=1e-6)
    with pytest.raises(ValueError, match="dof"):
        student_t_quantile(0.975, 0)


def test_mean_ci_by_hand():
    # values 0.2, 0.4, 0.6: mean 0.4, s = 0.2, n = 3 → half-width t(0.975, 2) · 0.2 / √3.
    mean, half, n = mean_ci([0.2, 0.4, 0.6, np.nan])
    assert (mean, n) == (pytest.approx(0.4), 3)
    assert half == pytest.approx(T975_2 * 0.2 / math.sqrt(3), rel=1e-9)
    assert mean_ci([0.2, 0.4, 0.6], ci="normal")[1] == pytest.approx(1.959964 * 0.2 / math.sqrt(3), rel=1e-6)
    m1, h1, n1 = mean_ci([0.7])
    assert (m1, n1) == (0.7, 1) and math.isnan(h1)
    assert mean_ci([])[2] == 0


def _records():
    recs = [{"category": "Easy", "type": "Movable", "iou": v, "x": 0.1, "y": 0.2, "theta": 0.3, "shape": 0.4}
            for v in (0.2, 0.4, 0.6)]
    recs.append({"category": "Hard", "type": "Static 1", "iou": 0.5, "x": 0.1, "y": 0.1, "theta": None, "shape": 0.1})
    return recs


def test_summarise_rows_means_and_ci():
    rows = summarise(_records())
    assert [(r.category, r.type) for r in rows] == list(TABLE_ROWS)
    easy = rows[0]
    assert easy.n == 3
    assert easy.mean["iou"] == pytest.approx(0.4)
    assert easy.ci["iou"] == pytest.approx(T975_2 * 0.2 / math.sqrt(3))
    assert easy.mean["theta"] == pytest.approx(0.3) and easy.ci["x"] == pytest.approx(0.0)
    assert easy.paper == PAPER_TABLE_I[("Easy", "Movable")]
    hard1 = rows[5]
    assert hard1.n == 1 and hard1.mean["iou"] == 0.5 and math.isnan(hard1.ci["iou"])
    assert math.isnan(hard1.mean["theta"])                       # static θ omitted as in the paper
    assert rows[1].n == 0 and math.isnan(rows[1].mean["iou"])    # empty row kept


def test_summarise_extra_rows_and_errors():
    extra = {"category": "Hard", "type": "Static 3", "iou": 0.1, "x": 0, "y": 0, "theta": 0, "shape": 0}
    rows = summarise(_records() + [extra])
    assert (rows[-1].category, rows[-1].type, rows[-1].n) == ("Hard", "Static 3", 1)
    assert rows[-1].paper["iou"] is None
    with pytest.raises(ValueError, match="category"):
        summarise([{"category": "hard", "type": "Movable"}])
    with pytest.raises(ValueError, match="type"):
        summarise([{"category": "Hard", "type": "Static"}])
    with pytest.raises(ValueError, match="type"):
        summarise([{"category": "Easy", "type": "Static 1"}])
    with pytest.raises(ValueError, match=r"records\[0\]"):
        summarise([{"category": "Easy"}])


def test_static_theta_kept_on_request():
    rows = summarise(_records() + [{"category": "Easy", "type": "Static", "iou": 1, "x": 0, "y": 0,
                                    "theta": 0.25, "shape": 0}], static_theta=True)
    assert rows[1].mean["theta"] == 0.25


def test_metrics_table_keys_and_json():
    table = metrics_table(summarise(_records()))
    assert len(table) == 7
    assert all(tuple(row) == TABLE_KEYS for row in table)
    assert table[0] == {"category": "Easy", "type": "Movable", "iou": pytest.approx(0.4), "x": pytest.approx(0.1),
                        "y": pytest.approx(0.2), "theta": pytest.approx(0.3), "shape": pytest.approx(0.4), "n": 3}
    assert table[1]["iou"] is None and table[1]["n"] == 0
    json.dumps(table, allow_nan=False)                           # no NaN reaches metrics.json
    with_ci = metrics_table(summarise(_records()), with_ci=True)
    assert with_ci[0]["iou_ci"] == pytest.approx(T975_2 * 0.2 / math.sqrt(3))


def test_markdown_has_the_paper_rows():
    md = table_markdown(summarise(_records()))
    rows = [line for line in md.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert len(rows) == 7
    cells = [[c.strip() for c in r.strip("|").split("|")] for r in rows]
    assert [c[1] for c in cells] == [t for _, t in TABLE_ROWS]
    assert [c[0] for c in cells] == ["Easy", "", "Medium", "", "Hard", "", ""]
    assert cells[0][2] == f"0.400 ± {T975_2 * 0.2 / math.sqrt(3):.3f} (0.473)"
    assert cells[0][-1] == "3"
    assert cells[1][2] == "– (0.501)" and cells[1][5] == "– (–)"   # empty row; static θ
    assert cells[5][2] == "0.500 (0.432)"                          # n = 1: no interval
    assert "IoU ↑" in md and "θ ↓" in md


def test_csv_and_write_tables(tmp_path):
    summary = summarise(_records())
    rows = list(csv.DictReader(io.StringIO(table_csv(summary))))
    assert [(r["category"], r["type"]) for r in rows] == list(TABLE_ROWS)
    assert float(rows[0]["iou"]) == pytest.approx(0.4) and float(rows[0]["iou_paper"]) == 0.473
    assert rows[1]["iou"] == "" and rows[1]["theta_paper"] == "" and rows[6]["shape_paper"] == "0.12"
    write_tables(summary, markdown_path=tmp_path / "t" / "table1.md", csv_path=tmp_path / "table1.csv")
    assert (tmp_path / "t" / "table1.md").read_text(encoding="utf-8") == table_markdown(summary)
    assert (tmp_path / "table1.csv").read_text(encoding="utf-8") == table_csv(summary)


def test_static_type_labels_order_along_corridor():
    is_static = np.array([[True, False, True], [True, True, False]])
    x = np.array([[2.4, 1.0, 1.9], [1.5, 1.5, 0.8]])           # scene 2: tie → lower index first
    labels = static_type_labels(is_static, x, category="Hard")
    assert labels.tolist() == [["Static 2", "Movable", "Static 1"], ["Static 1", "Static 2", "Movable"]]
    present = np.array([[True, True, False], [True, True, True]])
    labels = static_type_labels(is_static, x, category="Hard", present=present)
    assert labels.tolist()[0] == ["Static 1", "Movable", ""]
    assert static_type_labels([True, False], [2.0, 1.0], category="Medium").tolist() == ["Static", "Movable"]
    with pytest.raises(ValueError, match="x"):
        static_type_labels([True, False], [1.0], category="Hard")
    with pytest.raises(ValueError, match="category"):
        static_type_labels([True], [1.0], category="Extreme")


def test_records_from_final_end_to_end():
    # One Hard scene, T = 3, N = 3: movable (x 1.0) and statics at x 2.5 and 2.0, all in
    # contact at the last step; predictions exact except the far static, 0.5 m off in x.
    T, N = 3, 3
    true = np.array([[1.0, 0, 0, 0.4, 1.0], [2.5, 0.5, 0, 0.4, 1.0], [2.0, -0.5, 0, 0.4, 1.0]])
    true = np.broadcast_to(true, (T, N, 5)).copy()
    pred = true.copy()
    pred[:, 1, 0] += 0.2
    window = np.zeros((T, N), bool)
    window[1:, :2] = True                                     # the third box is never touched
    final = metrics_at_final(pred, true, window)
    types = static_type_labels([False, True, True], true[0, :, 0], category="Hard")
    recs = records_from_final(final, "Hard", types)
    assert [(r["type"], r["obstacle"], r["t_final"]) for r in recs] == [("Movable", 0, 2), ("Static 2", 1, 2)]
    assert recs[0]["iou"] == pytest.approx(1.0)
    assert recs[1]["x"] == pytest.approx(0.2)
    assert recs[1]["iou"] == pytest.approx(0.2 / 0.6)          # 0.4-wide boxes 0.2 apart: 0.2/0.6
    table = metrics_table(summarise(recs))
    assert [row["n"] for row in table] == [0, 0, 0, 0, 1, 0, 1]


def test_scene_row_labels_by_box_count_and_x():
    from probe.eval.tables import scene_row_labels

    present = np.array([[1, 0, 0], [1, 1, 0], [1, 1, 1], [0, 0, 0]], bool)
    static = np.array([[0, 0, 0], [0, 1, 0], [0, 1, 1], [0, 0, 0]], bool)
    x = np.array([[1.0, 0, 0], [1, 2, 0], [1, 2.5, 2.0], [0, 0, 0]])
    assert scene_row_labels(present, static, x).tolist() == [
        ["Easy Movable", "", ""], ["Medium Movable", "Medium Static", ""],
        ["Hard Movable", "Hard Static 2", "Hard Static 1"],  # the static box nearer the start is Static 1
        ["", "", ""]]
    with pytest.raises(ValueError, match=r"\(B, N\)"):
        scene_row_labels(present, static, x[:3])


def _rec(scene, iou, type_="Movable", category="Easy", difficulty="easy", obstacle=0):
    return {"category": category, "type": type_, "difficulty": difficulty, "scene": scene, "obstacle": obstacle,
            "iou": iou, "x": 0.1, "y": 0.2, "theta": 0.3, "shape": 0.05}


def test_paired_deltas_by_hand():
    from probe.eval.tables import paired_deltas, paired_markdown

    ours = [_rec(0, 0.5), _rec(1, 0.6), _rec(2, 0.4), _rec(3, 0.9),  # scene 3: only ours scores it
            _rec(0, 0.7, "Static", obstacle=1)]
    ref = [_rec(2, 0.4), _rec(0, 0.3), _rec(1, 0.5), _rec(0, 0.6, "Static", obstacle=1)]
    rows = {(r["category"], r["type"]): r for r in paired_deltas(ours, ref)}
    em = rows[("Easy", "Movable")]
    # Differences 0.2, 0.1, 0.0: mean 0.1, s = 0.1, t(0.975, 2) = 4.3027 → 4.3027 · 0.1 / √3.
    assert em["n"] == 3 and em["iou"] == pytest.approx(0.1)
    assert em["iou_ci"] == pytest.approx(4.302653 * 0.1 / math.sqrt(3), rel=1e-5)
    assert em["x"] == pytest.approx(0.0) and em["x_ci"] == pytest.approx(0.0)
    es = rows[("Easy", "Static")]
    assert es["n"] == 1 and es["iou"] == pytest.approx(0.1) and es["iou_ci"] is None and es["theta"] is None
    assert rows[("Hard", "Static 2")]["n"] == 0 and rows[("Hard", "Static 2")]["iou"] is None
    md = paired_markdown(paired_deltas(ours, ref), "ORM", "stage11")
    assert "| Easy | Movable | +0.100 ± 0.248 |" in md and "ORM − stage11" in md


def test_paired_deltas_refuse_other_rollouts():
    from probe.eval.tables import paired_deltas

    with pytest.raises(ValueError, match="Easy Movable in records but Easy Static in reference"):
        paired_deltas([_rec(0, 0.5)], [_rec(0, 0.5, "Static")])
    with pytest.raises(ValueError, match=r"reference\[0\] lacks keys \['scene'\]"):
        paired_deltas([_rec(0, 0.5)], [{"category": "Easy", "type": "Movable", "difficulty": "easy", "obstacle": 0}])
