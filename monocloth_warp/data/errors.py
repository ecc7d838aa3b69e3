"""Problems found while reading a subject, collected so that one error reports all of them.

Loading never stops at the first bad file and never returns a partial subject: every reader adds
what it finds wrong to a :class:`Problems` collector, naming the file and the field, and the loader
raises one :class:`SubjectError` listing them all once it has looked at everything.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from monocloth_warp.errors import UserError

# How many problems the error message lists; the exception keeps all of them in ``problems``.
_SHOWN = 25


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a subject: the file (relative to the subject root), the field, what was expected."""

    file: str
    field: str
    message: str

    def __str__(self) -> str:
        where = f"{self.file} [{self.field}]" if self.field else self.file
        return f"{where}: {self.message}"


class SubjectError(UserError):
    """A subject could not be read or written; ``problems`` lists every problem found.

    A :class:`~monocloth_warp.errors.UserError` (and so a ``ValueError``): the data is at fault.
    """

    def __init__(self, root: str | Path, problems: list[Problem] | tuple[Problem, ...]) -> None:
        self.root = str(root)
        self.problems = tuple(problems)
        lines = [f"{self.root}: {len(self.problems)} problem(s) in the subject:"]
        lines += [f"  - {p}" for p in self.problems[:_SHOWN]]
        if len(self.problems) > _SHOWN:
            lines.append(f"  ... and {len(self.problems) - _SHOWN} more (see SubjectError.problems)")
        super().__init__("\n".join(lines))


class Problems:
    """Collects :class:`Problem` entries for one subject root and raises them together."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.items: list[Problem] = []

    def rel(self, path: str | Path) -> str:
        """``path`` relative to the subject root when it lies inside it."""
        path = Path(path)
        try:
            return str(path.relative_to(self.root))
        except ValueError:
            return str(path)

    def add(self, file: str | Path, field: str, message: str) -> None:
        self.items.append(Problem(self.rel(file), field, message))

    def __len__(self) -> int:
        return len(self.items)

    def __bool__(self) -> bool:
        return bool(self.items)

    def raise_if_any(self) -> None:
        if self.items:
            raise SubjectError(self.root, self.items)
