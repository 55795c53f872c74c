"""Gaussian-splat reconstruction: a differentiable rasterizer (our CPU one, gsplat on CUDA),
the trainer with the paper's alpha loss, 3DGS PLY files and the evaluation.

Modules: ``sh`` (spherical harmonics), ``project`` (EWA projection), ``raster_cpu`` (our
tile-free, pair-sorted compositor), ``rasterize`` (the one entry point and backend choice),
``ply`` (3DGS PLY files), ``data`` (capture → training views), ``hull`` (visual hull),
``losses``, ``strategy`` (densification), ``model``, ``train``, ``evaluate``.
"""
