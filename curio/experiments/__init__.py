"""The paper's experiments, built on the public API of the other curio packages.

Section 5 (offline learning): :func:`run_cv_experiment` collects or loads pushes,
cross-validates the world model at several training-set sizes (all folds of a
size as one stacked model) and writes Fig. 4 and Figs. 8-9
(``scripts/train_world_model.py``).

Section 7 (active learning): :func:`run_curiosity_experiment` trains the
offline machine on D_0, runs the active loop (IAC) and its baselines per seed,
and writes Table 1 and Figs. 5-7 (``scripts/curiosity_collect.py``).

Neither is needed to use curio's parts: :mod:`curio.envs`,
:mod:`curio.world_models` and :mod:`curio.intrinsic` do not import this package.

Reference: S. Roa and G.-J. Kruijff, "Offline and active gradient-based learning
strategies in a pushing scenario", DFKI GmbH.
"""

from __future__ import annotations

from curio.experiments._curiosity import (
    D0_POSITIONS,
    RESUME_FREE,
    RUN_FORMAT,
    CuriosityConfig,
    format_table,
    interest_factory,
    load_config,
    load_loop_result,
    push_positions,
    restore_learner,
    run_curiosity_experiment,
    run_loop,
)
from curio.experiments._curiosity_plots import (
    plot_partition,
    plot_region_frequency,
    plot_region_progress,
    plot_start_position_frequency,
    sliding_frequency,
    write_figures,
)
from curio.experiments._consolidation import ConsolidationSetting, reconsolidate, tune_consolidation
from curio.experiments._curves import learning_curves, write_curves
from curio.experiments._pool import POOL_FREE, plot_pooled, pooled_comparison
from curio.experiments._methods import ALIASES, ALL_METHODS, FLOOR_METHODS, IAC_FAMILY, METHODS, check_methods, describe_methods, method_options, method_spec, method_tags
from curio.experiments._stats import MAX_RESAMPLES, format_paired, geometric_ratio, paired, paired_statistics, write_statistics
from curio.experiments._push import push_region_learner
from curio.experiments._replay import ORDERS, REPLAY_LEARNERS, replay_loop, replay_pushes
from curio.experiments._cv import load_or_collect_pushes, make_logger, run_cv_experiment
from curio.experiments._cv_plots import euler_to_matrix, plot_polyflap_prediction, plot_sse_vs_size, polyflap_corners

__all__ = [
    "ALIASES",
    "check_methods",
    "describe_methods",
    "method_options",
    "method_spec",
    "method_tags",
    "ALL_METHODS",
    "FLOOR_METHODS",
    "D0_POSITIONS",
    "IAC_FAMILY",
    "MAX_RESAMPLES",
    "METHODS",
    "ORDERS",
    "POOL_FREE",
    "REPLAY_LEARNERS",
    "RESUME_FREE",
    "RUN_FORMAT",
    "ConsolidationSetting",
    "CuriosityConfig",
    "euler_to_matrix",
    "format_paired",
    "format_table",
    "geometric_ratio",
    "interest_factory",
    "learning_curves",
    "paired",
    "paired_statistics",
    "push_positions",
    "load_config",
    "load_loop_result",
    "load_or_collect_pushes",
    "make_logger",
    "plot_partition",
    "plot_polyflap_prediction",
    "plot_pooled",
    "plot_region_frequency",
    "plot_region_progress",
    "plot_sse_vs_size",
    "plot_start_position_frequency",
    "polyflap_corners",
    "pooled_comparison",
    "push_region_learner",
    "reconsolidate",
    "replay_loop",
    "replay_pushes",
    "restore_learner",
    "run_curiosity_experiment",
    "run_cv_experiment",
    "run_loop",
    "sliding_frequency",
    "tune_consolidation",
    "write_curves",
    "write_figures",
    "write_statistics",
]
