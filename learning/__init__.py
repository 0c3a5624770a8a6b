"""Grasp-attention teacher and TMA student (torch; install the ``learn`` extra).

Modules: ``features`` (observation → vectors, numpy), ``teacher`` (grasp attention),
``student`` (CNN + THM + TMA + GRU, and the ablation variants), ``ppo``, ``dagger``,
``checkpoint``, ``policies`` (``load_policy`` for ``devigrasp bench``). Training that needs the
simulator lives in ``devigrasp.training`` (``devigrasp train teacher|student``); this package
talks to environments only through observation attributes and imports no simulator.
Importing this package does not import torch.
"""

import os as _os
import sys as _sys

REPRODUCIBLE_KERNELS = {"MKL_CBWR": "COMPATIBLE", "ATEN_CPU_CAPABILITY": "default", "ONEDNN_MAX_CPU_ISA": "SSE41"}
"""The environment that makes torch's CPU inference give the same bits on any x86-64 CPU:
MKL's conditional numerical reproducibility, ATen's non-vectorized kernels and oneDNN's SSE4.1
code path. Without it MKL, ATen and oneDNN pick kernels by the CPU's instruction set (AVX2,
AVX-512…), whose sums differ in the last bits; a learned policy's episode amplifies that into
another episode; pinned, the same episodes at the same policy time per step. Training does
not pin (ATen's vectorized kernels serve the backward passes)."""


def pin_cpu_kernels() -> bool:
    """Set ``REPRODUCIBLE_KERNELS`` (what the environment sets already wins) before torch is
    imported. Returns False, changing nothing, when torch is already imported (then the
    kernels are chosen). ``devigrasp bench`` calls it before it loads a learned policy."""
    if "torch" in _sys.modules:
        return False
    for key, value in REPRODUCIBLE_KERNELS.items():
        _os.environ.setdefault(key, value)
    return True
