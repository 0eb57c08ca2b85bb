"""`mcrr report RUN_DIRS...`: win rates of checkpoints on every source and unseen task of their
series, in the layout of the paper's Tables 1-3, with the paper's numbers beside ours; and
`mcrr curves`: learning curves from the runs' metric logs.

    runs.py              which method each run is, its training evaluations, its evaluations
    evaluation_cache.py  stored evaluations, keyed by everything a result depends on
    tables.py            the paper-layout tables and the methods compared
    statistics.py        Welch's t-test between methods, the paper's ordering checked
    curves.py            learning curves and the fine-tuning section
"""

from .curves import (
    compare_curves_markdown,
    finetune_markdown,
    group_per_interval,
    learning_curves_markdown,
    mean_result,
    parse_same_task,
    read_curve,
    record_steps,
    rename_tasks,
)
from .evaluation_cache import EvaluationCache, evaluation_key
from .runs import collapsed, evaluate_runs, label_methods, method_of, run_setting, training_eval_summary
from .statistics import PAPER_ORDERING, ordering_verdict, welch_test
from .tables import (
    METHOD_ORDER,
    PAPER_COLUMN,
    build_tables,
    comparison_markdown,
    paper_numbers,
    run_means,
    to_markdown,
    write_csv,
)

__all__ = [
    "compare_curves_markdown",
    "finetune_markdown",
    "group_per_interval",
    "learning_curves_markdown",
    "mean_result",
    "parse_same_task",
    "read_curve",
    "record_steps",
    "rename_tasks",
    "EvaluationCache",
    "evaluation_key",
    "collapsed",
    "evaluate_runs",
    "label_methods",
    "method_of",
    "run_setting",
    "training_eval_summary",
    "PAPER_ORDERING",
    "ordering_verdict",
    "welch_test",
    "METHOD_ORDER",
    "PAPER_COLUMN",
    "build_tables",
    "comparison_markdown",
    "paper_numbers",
    "run_means",
    "to_markdown",
    "write_csv",
]
