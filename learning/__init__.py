"""Grasp-attention teacher and TMA student (torch; install the ``learn`` extra).

Nothing is implemented here yet: the learning issue builds it. Importing this
package does not import torch.
"""
