"""Fit effect parameters to references: solvers, losses, evaluation and reports.

`fit` is the entry point; it takes a `ssfx.tasks.Task` (or its name in the
task table, `ssfx.tasks.TASKS`), or any function `(params, inputs, key) ->
prediction` with its `Sample`s. `evaluate` scores parameters with the
metrics of `ssfx.testing`. `stream_frames` reads a dataset's frames from
disk as a fit needs them (`load_frames` holds them in memory). The engine
knows no effect by name.
"""

from .._task import Sample as Sample, Task as Task
from ._domain import Domain as Domain
from ._evaluate import (
    METRICS as METRICS,
    evaluate as evaluate,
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
from ._stream import FrameStream as FrameStream, stream_frames as stream_frames
