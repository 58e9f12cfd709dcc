"""Choose Numba's threading layer before any parallel kernel runs: TBB or OpenMP, not workqueue."""

import numba

if numba.config.THREADING_LAYER == "default":
    numba.config.THREADING_LAYER_PRIORITY = ["tbb", "omp", "workqueue"]
