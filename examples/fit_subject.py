"""Fit a cloth-decoupled, animatable Gaussian avatar to a monocular video — the main job of monocloth_warp.

With no arguments it fits the embedded default subject (a synthetic video of an Anny body in a
simulated dress, generated on first use and cached) with the ``default`` preset on the CPU, then
writes the avatar, the evaluation (metrics.json, a GT | ours | error sheet, loss curves) into the run
directory. ``--device cuda`` runs the same code on a GPU.

    python examples/fit_subject.py                                  # default subject, CPU
    python examples/fit_subject.py --preset fast                    # a smoke run in seconds
    python examples/fit_subject.py path/to/subject --device cuda --preset paper --out runs/mine
    python examples/fit_subject.py --out runs/default --resume      # continue an interrupted run

It is a thin wrapper around ``monocloth fit`` (same options; ``monocloth fit --help`` lists them).
"""

from __future__ import annotations

import sys

from monocloth_warp.cli import main

if __name__ == "__main__":
    sys.exit(main(["fit", *sys.argv[1:]]))
