"""A compact PPO library on PyTorch for populations of independent trainings.

Knows tensors and environments only: nothing here imports ``taichi_capillary`` or ``lbm``.
"""
