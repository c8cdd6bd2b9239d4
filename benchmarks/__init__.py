"""ssfx benchmarks: `python -m benchmarks.run --help`.

Not part of the installed package and not run by the tests. Add an entry by
writing a `benchmarks/bench_<effect>.py` module that registers setup functions
with `@benchmark` (the runner imports every `bench_*` module it finds).
"""

from ._registry import (
    DEFAULT_SIZES as DEFAULT_SIZES,
    Case as Case,
    Context as Context,
    Skip as Skip,
    benchmark as benchmark,
)
