"""Fitting an avatar to a subject: the training loop, losses, schedules, checkpoints, the end-of-fit
evaluation (the protocol itself is :mod:`monocloth_warp.evaluation.protocol`).

Installed as ``monocloth_warp.training``; it builds on ``monocloth_warp`` (body, avatar, cloth, data,
evaluation) and ``monocloth_warp.kernels``, never the other way round.
"""
