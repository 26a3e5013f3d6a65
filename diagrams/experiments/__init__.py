"""The paper's experiments on the simulated tasks: the comparison of Table 2 and the ablations of Section 7.

Everything runs as sweep jobs (`sweep`): JSON job dicts naming a function of this package, each
with its own run folder (config, seed, versions, timings), skipped when already finished, so a re-run
resumes. The modules:

- `sweep`: the sweep itself (`run_sweep`): run folders, resuming, local processes or Ray;
- `profiles`: the budgets of a run (`ExperimentProfile`, `PROFILES`) and the task and method names;
- `jobs`: the sweep jobs, pretraining (`pretrain_job`, through `diagrams.pipeline`'s one pretraining path)
  and the method runs (`method_job`), and the job dicts naming them;
- `compare`: Table 2 end to end; `ablations`: the Section 7 studies;
- `report`: aggregation over seeds, Table 2 as Markdown and CSV, the learning curves (mean with a min-max
  band over seeds, like Figure 6), drawn by `plots` (learning curves, module activation heatmaps).

Job dicts name their functions as `diagrams.experiments:<name>`, so the names below are part of the stored
run folders: a resumed run finds its jobs by them.
"""

from diagrams.pipeline import load_transitions
from sf_policy.adl import HandPostureConfig, write_egodex_style

from .ablations import (
    ABLATION_CONTROLS,
    DATASET_SOURCE_ACTIVITIES,
    MODULE_COUNTS,
    PAPER_MODULES,
    STUDIES,
    STUDY_NOTES,
    StudyResult,
    Variant,
    check_study_tasks,
    random_activities,
    relative_gain,
    run_study,
    study_headline,
    study_variants,
    write_study_table,
)
from .compare import CompareResult, compare
from .jobs import (
    CHECKPOINT_FILE,
    TRANSITIONS_FILE,
    ActivationRecorder,
    build_agent,
    egodex_job,
    method_definition,
    method_job,
    method_pretraining,
    pretrain_definition,
    pretrain_job,
    run_pretraining,
    task_config,
)
from .profiles import (
    BASELINES,
    CONTROLS,
    DEFAULT_METHODS,
    HARDER_TASKS,
    METHODS,
    PAPER_TASKS,
    PROFILES,
    ExperimentProfile,
    get_profile,
    method_label,
    parse_list,
    profile_from_args,
    task_label,
    task_names,
)
from .report import TABLE_METRICS, aggregate, curves_by, headline, table_rows, write_learning_curves, write_table

__all__ = [
    "ABLATION_CONTROLS",
    "DATASET_SOURCE_ACTIVITIES",
    "MODULE_COUNTS",
    "PAPER_MODULES",
    "STUDIES",
    "STUDY_NOTES",
    "StudyResult",
    "Variant",
    "check_study_tasks",
    "random_activities",
    "relative_gain",
    "run_study",
    "study_headline",
    "study_variants",
    "write_study_table",
    "CompareResult",
    "compare",
    "CHECKPOINT_FILE",
    "TRANSITIONS_FILE",
    "ActivationRecorder",
    "build_agent",
    "egodex_job",
    "load_transitions",
    "method_definition",
    "method_job",
    "method_pretraining",
    "pretrain_definition",
    "pretrain_job",
    "run_pretraining",
    "task_config",
    "BASELINES",
    "CONTROLS",
    "HARDER_TASKS",
    "method_label",
    "DEFAULT_METHODS",
    "METHODS",
    "PAPER_TASKS",
    "PROFILES",
    "task_label",
    "task_names",
    "ExperimentProfile",
    "get_profile",
    "parse_list",
    "profile_from_args",
    "TABLE_METRICS",
    "aggregate",
    "curves_by",
    "headline",
    "table_rows",
    "write_learning_curves",
    "write_table",
    "HandPostureConfig",
    "write_egodex_style",
]
