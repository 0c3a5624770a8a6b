"""Grasp-attention teacher and TMA student (torch; install the ``learn`` extra).

Modules: ``features`` (observation → vectors, numpy), ``teacher`` (grasp attention),
``student`` (CNN + THM + TMA + GRU, and the ablation variants), ``ppo``, ``dagger``,
``checkpoint``, ``policies`` (``load_policy`` for ``devigrasp bench``). Training that needs the
simulator lives in ``devigrasp.train`` (``devigrasp train teacher|student``); this package
talks to environments only through observation attributes and imports no simulator.
Importing this package does not import torch.
"""
