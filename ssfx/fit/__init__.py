"""Fit effect parameters to references: solvers, losses, tasks and reports.

`fit` is the entry point; `Task`/`Sample` describe an effect as a fitting
problem (each effect package defines its tasks); `evaluate` scores fitted
parameters with the metrics of `ssfx.testing`.
"""

from ._domain import Domain as Domain
from ._evaluate import (
    METRICS as METRICS,
    evaluate as evaluate,
    find_frames as find_frames,
    load_frames as load_frames,
    predict as predict,
)
from ._fit import (
    SOLVERS as SOLVERS,
    FitError as FitError,
    FitResult as FitResult,
    GridSearch as GridSearch,
    fit as fit,
    get_solver as get_solver,
    stack_samples as stack_samples,
)
from ._losses import (
    LOSSES as LOSSES,
    MSE as MSE,
    SSIM as SSIM,
    RelMSE as RelMSE,
    get_loss as get_loss,
    ssim_map as ssim_map,
)
from ._report import (
    load_params as load_params,
    save_params as save_params,
    write_report as write_report,
)
from ._task import (
    Sample as Sample,
    Task as Task,
    get_task as get_task,
    task_names as task_names,
)
