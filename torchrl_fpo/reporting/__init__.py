"""Reports of run folders: reading them back (:mod:`.runs`), their tables (:mod:`.tables`), the statistics that
compare methods (:mod:`.statistics`), plots (:mod:`.plots`), the paper's numbers (:mod:`.paper`) and the generated
page of an experiment folder (:mod:`.pages`)."""

from torchrl_fpo.reporting.pages import (
    compared_folders,
    experiment_readme,
    included_runs,
    learning_curve_groups,
    plot_psi_schedule,
    pooled_rows,
    provenance_lines,
    run_variable,
    write_report,
)
from torchrl_fpo.reporting.paper import PAPER
from torchrl_fpo.reporting.plots import (
    LEGEND_INSIDE_MAX,
    common_iterations,
    every_label,
    metric_curves,
    moving_average,
    plot_learning_curves,
    plot_psi_mean,
    plot_velocity_histograms,
    series_styles,
)
from torchrl_fpo.reporting.runs import label_variants, load_runs, read_metrics, unfinished_runs
from torchrl_fpo.reporting.statistics import compare_methods
from torchrl_fpo.reporting.tables import (
    format_markdown,
    paired_comparison_markdown,
    per_theta_markdown,
    quartiles,
    results_table,
    statistics_markdown,
)

__all__ = [
    "load_runs",
    "label_variants",
    "read_metrics",
    "unfinished_runs",
    "quartiles",
    "results_table",
    "format_markdown",
    "statistics_markdown",
    "paired_comparison_markdown",
    "per_theta_markdown",
    "compare_methods",
    "metric_curves",
    "series_styles",
    "common_iterations",
    "every_label",
    "plot_learning_curves",
    "moving_average",
    "plot_psi_mean",
    "plot_velocity_histograms",
    "LEGEND_INSIDE_MAX",
    "PAPER",
    "write_report",
    "experiment_readme",
    "provenance_lines",
    "learning_curve_groups",
    "compared_folders",
    "included_runs",
    "pooled_rows",
    "run_variable",
    "plot_psi_schedule",
]
