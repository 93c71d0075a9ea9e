"""A D2Q9 lattice-Boltzmann library on Taichi.

Knows masks and fields only: nothing here imports ``taichi_capillary`` or ``rl``.
"""
