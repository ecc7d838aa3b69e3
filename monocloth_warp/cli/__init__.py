"""The ``monocloth`` command line: ``monocloth <command> [options]`` (``monocloth --help`` lists them).

**One module per subcommand.** Every module of this package whose name does not start with an
underscore is a subcommand, found at start-up; it defines a ``COMMAND``::

    # monocloth_warp/cli/fit.py
    \"\"\"Fit an avatar to a subject. (The docstring is the subcommand's --help text.)\"\"\"
    import argparse
    from ._command import Command

    def add_arguments(parser: argparse.ArgumentParser) -> None:
        parser.add_argument("subject", help="subject folder")

    def run(args: argparse.Namespace) -> int:
        from monocloth_warp.training import ...  # heavy imports here, not at module level
        ...
        return 0

    COMMAND = Command("fit", "fit an animatable avatar to a subject", add_arguments, run, __doc__, order=20)

Adding a subcommand (fit, eval, animate, render, transfer, export, bench) is adding that one file;
nothing else changes. ``order`` places it in ``monocloth --help`` (synth 10, fit 20, eval 30,
animate 40, render 50, transfer 60, export 70, view 75, bench 80). Keep module-level imports light (argparse,
pathlib, this package) so ``monocloth --help`` stays instant; import torch, Warp and the library
inside ``run``.

**Conventions shared by every subcommand** (:mod:`._command`):

* ``--help`` on each, from argparse; the module docstring is the description (with examples).
* User errors — a missing file, a wrong format, a bad value — exit with status 2 and one line
  ``monocloth <command>: error: <what was expected>`` on stderr, without a traceback. Library code
  raises :class:`monocloth_warp.errors.UserError` for them (``SubjectError`` is one); the CLI also
  maps ``FileNotFoundError``, ``FileExistsError``, ``NotADirectoryError``, ``IsADirectoryError`` and
  ``PermissionError``. Validate option values inside :func:`._command.user_input` so their
  ``ValueError`` counts as the user's, and devices with :func:`._command.checked_device` before any
  work. Anything else is a bug (or an input nothing checks yet): one line
  ``monocloth <command>: internal error: …``, status 1. ``monocloth --debug <command>`` (or
  ``MONOCLOTH_TRACEBACK=1``) shows the traceback of every error instead.
* Results go to stdout (``synth`` prints the subject folder, so ``$(monocloth synth -q)`` works);
  progress and logs go to stderr; ``-q`` silences them. Warp's own messages are kept to warnings.
"""

from ._command import Command, main

__all__ = ["Command", "main"]
