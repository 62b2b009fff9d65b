"""One exception family for every input the STL engine rejects."""

from __future__ import annotations


class STLError(ValueError):
    """A formula, constant, signal or spec that the STL engine rejects."""


class STLSyntaxError(STLError):
    """A located error in formula text.

    ``line`` and ``column`` are 1-based and point into the formula text; the message ends with
    the offending line and a caret under the column.
    """

    def __init__(self, message: str, text: str, line: int, column: int, source: str = ""):
        self.reason = message
        self.text = text
        self.line = int(line)
        self.column = int(column)
        self.source = source
        super().__init__(self._render())

    def _render(self) -> str:
        lines = self.text.splitlines() or [""]
        shown = lines[min(max(self.line, 1), len(lines)) - 1]
        where = f"{self.source}: " if self.source else ""
        caret = " " * (max(self.column, 1) - 1) + "^"
        return f"{where}line {self.line}, column {self.column}: {self.reason}\n  {shown}\n  {caret}"

    def with_source(self, source: str) -> STLSyntaxError:
        """The same error, its message prefixed by where the formula came from."""
        return STLSyntaxError(self.reason, self.text, self.line, self.column, source)
