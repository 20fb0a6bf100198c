"""Imported first by the real-time scripts (hardware.py, emulate_rig.py, commission.py), before
numpy: numpy's BLAS then starts no worker thread. Such a thread stays at normal priority when
the script's loop enters SCHED_FIFO, and the loop waits on it whenever numpy hands it work:
beside busy processes, emulate_rig.py's loop waited 36-400 ms with no CPU of its own, and 7 of
12 runs of hardware.py stopped for want of replies; with one thread, 1 of 12. The loop's
matrices are 4x4: a second thread never paid."""

import os

for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(name, "1")
