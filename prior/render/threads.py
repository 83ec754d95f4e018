"""How many threads the compiled (numba) kernels use: as many as torch's intra-op pool.

Where numba's threading layer is OpenMP, its parallel loops and torch's operators run on the
same OpenMP pool, and each parallel loop sets that pool's thread count for the calling thread.
A kernel launched with a count other than torch's would therefore change torch's own count
for every later operator (and with it the order of torch's float sums), and two processes
that each ran kernels on every core would spin against each other. Matching torch's count
keeps both: a process given one thread (``fit-kitti --threads 1``, one shard a core) runs its
kernels serially, one given two shares each kernel's independent items over two.
"""

from __future__ import annotations

import numba
import torch


def match_torch_threads() -> int:
    """Set numba's thread count to torch's intra-op count (at most numba's pool) and return it.

    Example:
        >>> import torch
        >>> before = torch.get_num_threads()
        >>> torch.set_num_threads(1)
        >>> match_torch_threads()
        1
        >>> torch.set_num_threads(before)
    """
    wanted = torch.get_num_threads()
    current = numba.get_num_threads()  # the first call starts numba's pool, which can reset OpenMP's count
    if torch.get_num_threads() != wanted:
        torch.set_num_threads(wanted)
    count = max(1, min(wanted, numba.config.NUMBA_NUM_THREADS))
    if current != count:
        numba.set_num_threads(count)
    return count
