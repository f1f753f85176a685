"""Evaluation of PROBE's obstacle estimates: rotated IoU, pose/shape errors at the end of
each contact window, curves over the window, and the paper's Table I."""
from probe.eval.metrics import (
    BOX_FIELDS,
    METRIC_NAMES,
    FinalMetrics,
    WindowCurve,
    angle_error,
    box_corners,
    box_errors,
    contact_window_bounds,
    metrics_at_final,
    rotated_iou,
    window_curves,
)
from probe.eval.tables import (
    CATEGORIES,
    PAPER_TABLE_I,
    TABLE_KEYS,
    TABLE_ROWS,
    RowSummary,
    mean_ci,
    metrics_table,
    records_from_final,
    static_type_labels,
    student_t_quantile,
    summarise,
    table_csv,
    table_markdown,
    write_tables,
)

__all__ = [
    "BOX_FIELDS", "METRIC_NAMES", "FinalMetrics", "WindowCurve", "angle_error", "box_corners",
    "box_errors", "contact_window_bounds", "metrics_at_final", "rotated_iou", "window_curves",
    "CATEGORIES", "PAPER_TABLE_I", "TABLE_KEYS", "TABLE_ROWS", "RowSummary", "mean_ci",
    "metrics_table", "records_from_final", "static_type_labels", "student_t_quantile",
    "summarise", "table_csv", "table_markdown", "write_tables",
]
