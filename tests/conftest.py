import os

# The suite's linear algebra is many small QR and solves: one BLAS thread each is fastest, and on a loaded
# 2-core machine multi-threaded OpenBLAS made them ~25x slower (identify_linear 11 ms -> 290 ms). Set before
# NumPy is imported; CLI subprocesses inherit it. A value already set by the caller wins. Numba's parallel
# kernels get one thread too: `make test` runs two pytest workers on the two cores already.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import matplotlib  # noqa: E402

matplotlib.use("Agg")
