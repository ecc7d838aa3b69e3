"""Fitting an avatar to a subject: the training loop, losses, schedules, checkpoints, evaluation.

Installed as ``monocloth_warp.training``; it builds on ``monocloth_warp`` (body, avatar, cloth, data)
and ``monocloth_warp.kernels``, never the other way round.
"""
