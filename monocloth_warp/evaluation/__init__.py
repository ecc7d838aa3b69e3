"""Evaluation figures and tables: contact sheets of renders against ground truth, training curves, and
tables of finished fits.

* figures — :func:`comparison_sheet` (GT | ours | error heat map per frame), :func:`training_curves`
  (loss on a log axis and PSNR against step), :func:`colorize_error`
* plot — :func:`line_plot`, a small OpenCV line-chart renderer (axes, ticks, labels, legend, log scale)
* tables — :class:`~.tables.Column`, :func:`~.tables.markdown_table` and helpers: tables of finished
  fits read from their ``metrics.json`` and ``config.json`` (``examples/ablation.py``,
  ``examples/benchmarks/bench_quality.py``)
* report — what one evaluation shows: the contact sheet's rows (:func:`~.report.sheet_keys`), its
  figures (:func:`~.report.write_figures`) and the terminal table (:func:`~.report.summary_table`);
  the protocol that measures it is ``monocloth_warp.training.evaluate``

Independent of the training code: it draws (and tabulates) what it is given. The metrics themselves
live in :mod:`monocloth_warp.metrics`.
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
