"""taichi-capillary: chemotactic microrobots in blood capillaries.

Composes the lattice-Boltzmann library ``lbm`` and the PPO library ``rl`` with geometry,
chemical field, particle engine, environments, deployment and analysis. Importing this package
never initialises Taichi; the command line and the test fixtures do (see ``runtime.init_taichi``).
"""

__version__ = "0.1.0"
