"""Evaluation of fitted avatars: the protocol, and its figures and tables (contact sheets of renders
against ground truth, training curves, tables of finished fits).

* protocol — :func:`~.protocol.evaluate` (held-out frames, novel views, flicker, cloth geometry and
  optional test-time pose fitting into ``metrics.json``), :class:`~.protocol.EvalConfig`,
  :func:`~.protocol.evaluation_poses` and :func:`~.protocol.validation_psnr` (the fit's model
  selection); not imported here, so that the figures and tables load without the avatar code
* figures — :func:`comparison_sheet` (GT | ours | error heat map per frame), :func:`training_curves`
  (loss on a log axis and PSNR against step), :func:`colorize_error`
* plot — :func:`line_plot`, a small OpenCV line-chart renderer (axes, ticks, labels, legend, log scale)
* tables — :class:`~.tables.Column`, :func:`~.tables.markdown_table` and helpers: tables of finished
  fits read from their ``metrics.json`` and ``config.json`` (``examples/ablation.py``,
  ``examples/benchmarks/bench_quality.py``)
* report — what one evaluation shows: the contact sheet's rows (:func:`~.report.sheet_keys`), its
  figures (:func:`~.report.write_figures`) and the terminal table (:func:`~.report.summary_table`)

Below the training code: the fit imports the protocol for its end-of-run evaluation and model
selection, never the other way round. The metrics themselves live in :mod:`monocloth_warp.metrics`.
"""

from .figures import COLORBAR_HEIGHT, colorize_error, comparison_sheet, training_curves
from .plot import PALETTE, line_plot, log_ticks, nice_ticks

__all__ = [
    "COLORBAR_HEIGHT",
    "PALETTE",
    "colorize_error",
    "comparison_sheet",
    "line_plot",
    "log_ticks",
    "nice_ticks",
    "training_curves",
]
