"""Errors shared by the whole package.

:class:`UserError` is what library code raises for a problem the *user* can fix — a missing or
malformed input file, an option out of range, a subject that fails validation — as opposed to a
bug. The command line (:mod:`monocloth_warp.cli`) reports it as one line and exit status 2,
without a traceback; Python callers can catch it, or ``ValueError``, which it subclasses.
"""


class UserError(ValueError):
    """A problem with the user's input; the message says what was expected and where."""
