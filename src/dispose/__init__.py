"""dispose: multi-view multi-person 3D human pose estimation without 3D labels.

Layers, lowest first (a module imports only its own package and lower layers; enforced by
``tests/test_layering.py``):

0. cross-cutting helpers: :mod:`dispose.errors`, :mod:`dispose.checks`, :mod:`dispose.configio`,
   :mod:`dispose.fileio`, :mod:`dispose.threads`, :mod:`dispose.nested`, :mod:`dispose.precision`,
   :mod:`dispose.weights`.
1. :mod:`dispose.geometry` - cameras, distortion, triangulation (pure torch).
2. :mod:`dispose.data` - skeletons, frame structure, readers, heatmaps, synthetic scenes.
3. :mod:`dispose.assignment` - Stage I (hypergraph, sparse Sinkhorn, projected diffusion) and the
   ``Association`` result type; then :mod:`dispose.solvers` - training-free association solvers
   (COMPOSE-style, MvPose-style) built on its hypergraph.
4. :mod:`dispose.regression` - Stage II (hypergraph pose decoder).
5. :mod:`dispose.evaluation` (metrics), then :mod:`dispose.training` (loops; validates with the metrics).
6. :mod:`dispose.pipeline` - end-to-end methods; then :mod:`dispose.bench`, :mod:`dispose.cli`,
   :mod:`dispose.experiments`.
"""
__version__ = "0.1.0"
