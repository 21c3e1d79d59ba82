"""MeshIK (Sumner, Zwicker, Gotsman & Popović 2005): nonlinear blends of example meshes.

The engine in four modules, each below the one before:

- :mod:`lipsync.meshik.energy` -- :class:`MeshIK`: the blend energy, its evaluation, the
  nonlinear blend and MeshIK proper (Gauss-Newton on the weights);
- :mod:`lipsync.meshik.kernels` -- numba kernels of the per-triangle blend and its derivatives;
- :mod:`lipsync.meshik.sparse_cholesky` -- the sparse Cholesky factor of the Poisson system
  and its row-wise solves;
- :mod:`lipsync.meshik.deformation` -- triangle frames, deformation gradients, polar
  decomposition and rotation logarithms.
"""

from lipsync.meshik.energy import MeshIK, MeshIKResult

__all__ = ["MeshIK", "MeshIKResult"]
