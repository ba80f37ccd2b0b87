"""How many threads the numerical libraries use: torch's pool and the BLAS that numpy's products
call (OpenBLAS, set through ``threadpoolctl``). A policy's step at one robot is a few hundred small
operations; on a loaded machine (two training runs on two cores) a 2-thread pool waits for a core
that another process holds, and a call of a millisecond becomes several (measured: the candidate
network's scores at 16 robots, 16 ms with numpy's default two BLAS threads against 8 ms on one)."""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator

import torch
from threadpoolctl import ThreadpoolController


@functools.cache
def _blas() -> ThreadpoolController:
    """The BLAS libraries loaded (numpy's), found once."""
    return ThreadpoolController().select(user_api="blas")


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """Torch and BLAS on one thread within, the caller's counts restored after (about 5 us: each
    library's own setter, without ``threadpoolctl.limit``'s bookkeeping, which costs 15 us)."""
    threads, libs = torch.get_num_threads(), _blas().lib_controllers
    before = [lib.num_threads for lib in libs]
    torch.set_num_threads(1)
    for lib in libs:
        lib.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)
        for lib, n in zip(libs, before, strict=True):
            lib.set_num_threads(n)


def set_threads(n: int) -> None:
    """Torch and BLAS on ``n`` threads for the rest of the process (a training run's ``--threads``)."""
    torch.set_num_threads(n)
    _blas().limit(limits=n)
