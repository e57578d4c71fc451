"""dispose: multi-view multi-person 3D human pose estimation without 3D labels.

Layers, lowest first (a layer imports only layers below it):

1. :mod:`dispose.geometry` - cameras, distortion, triangulation (pure torch).
2. :mod:`dispose.data` - skeletons, frame structure, readers, synthetic scenes.
3. :mod:`dispose.assignment` - Stage I (hypergraph, sparse Sinkhorn, projected diffusion)
   and :mod:`dispose.solvers` - training-free association solvers (COMPOSE-style, MvPose-style).
4. :mod:`dispose.regression` - Stage II (hypergraph pose decoder).
5. :mod:`dispose.training`, :mod:`dispose.evaluation` - training loops, metrics.
6. :mod:`dispose.pipeline`, :mod:`dispose.cli` - end-to-end methods and the command line.
"""
__version__ = "0.1.0"
