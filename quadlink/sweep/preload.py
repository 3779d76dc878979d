"""What the local pool's fork server loads before it forks a worker (multiprocessing
'forkserver', `set_forkserver_preload`): the flying path and the batch engine's machine code,
so that each worker starts in milliseconds with everything loaded, from a process that has
never imported pyarrow and runs no other thread (forking a process with threads can deadlock
the child; Python 3.12 warns of it). OpenBLAS would start a thread per core when numpy
loads: one thread is what a sweep worker uses anyway.
"""
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy is imported
os.environ.setdefault("OMP_NUM_THREADS", "1")

from quadlink.sweep import flights  # noqa: E402

flights.warm()
