"""monocloth_warp: animatable, cloth-decoupled 3D Gaussian avatars from one monocular video.

Sub-packages:
    monocloth_warp.kernels   — differentiable Warp kernels (splatting, skinning, graph ops, cloth)
    monocloth_warp.training  — the fitting loop, losses, schedules, checkpoints and evaluation

Importing this package is cheap: it loads no Warp module and no body model.
"""

__version__ = "0.1.0"
