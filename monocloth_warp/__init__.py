"""monocloth_warp: animatable, cloth-decoupled 3D Gaussian avatars from one monocular video.

Sub-packages, from the bottom layer up (docs/architecture.md; imports point down only):
    monocloth_warp.kernels     — differentiable Warp kernels (splatting, skinning, graph ops, cloth), the ray caster
    monocloth_warp.body        — body models, motions, rigs;  monocloth_warp.metrics — image and geometry metrics
    monocloth_warp.cloth       — the XPBD cloth simulator and procedural garments
    monocloth_warp.data        — the subject format and dataset loaders
    monocloth_warp.avatar      — the Gaussian avatar (CloSim, garment layer, clothing transfer)
    monocloth_warp.synth       — the synthetic-video studio (the default subject)
    monocloth_warp.prepare     — a person's own video → a subject
    monocloth_warp.export, monocloth_warp.evaluation — files, figures and tables of a fitted avatar
    monocloth_warp.training    — the fitting loop, losses, schedules, checkpoints and evaluation
    monocloth_warp.cli         — the ``monocloth`` command line

Importing this package is cheap: it loads no Warp module and no body model.
"""

__version__ = "0.1.0"
