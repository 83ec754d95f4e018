"""match_torch_threads: the compiled kernels run on torch's thread count and leave it as it was."""

import subprocess
import sys
from pathlib import Path

import torch

from prior.render.threads import match_torch_threads

ROOT = Path(__file__).resolve().parents[2]


def test_the_kernels_take_torchs_count():
    import numba

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        assert match_torch_threads() == 1 and numba.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_starting_numbas_pool_leaves_torchs_count_alone():
    # In a fresh process the first parallel kernel starts numba's pool, which on the OpenMP
    # layer resets the count that torch's operators read.
    script = (
        "import torch, numpy as np\n"
        "torch.set_num_threads(1)\n"
        "from prior.render.threads import match_torch_threads\n"
        "from prior.render.selection_kernels import coverage_keys_by_image\n"
        "match_torch_threads()\n"
        "w = np.zeros((3, 3, 1), np.float32); b = np.zeros((4, 1), np.float32)\n"
        "coverage_keys_by_image(w, np.zeros((3, 1), np.float32), b, np.zeros(1, np.int64), 2, 4, 4)\n"
        "print(torch.get_num_threads())\n"
    )
    out = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "1"
