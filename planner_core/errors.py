"""The one error type planner_core raises for a bad input: the input's name as data.

Callers (the service's problem+json answers, a command line) read ``field``
and ``reason`` instead of parsing the message.
"""

from __future__ import annotations

__all__ = ["InvalidInputError"]


class InvalidInputError(ValueError):
    """An input of planner_core's public functions that fails a check.

    Parameters
    ----------
    field : str
        The input at fault, by its public name: ``occupancy``, ``prior``,
        ``start``, ``goal``, ``epsilon``, ``lambda1``, ``lambda2``, ``beta``,
        ``costs``, ``schedule``, ``growth``, ``incumbent``.
    reason : str
        Why it is invalid, for people; the message is ``"{field}: {reason}"``
        only when the reason does not already start with the field's name.
    cell : tuple of int, optional
        The first offending cell of a grid input: ``(row, col)``, or ``(x, y, z)`` in 3-D.
    """

    def __init__(self, field: str, reason: str, cell: tuple[int, ...] | None = None) -> None:
        super().__init__(reason if reason.startswith(field) else f"{field}: {reason}")
        self.field = field
        self.reason = reason
        self.cell = cell
