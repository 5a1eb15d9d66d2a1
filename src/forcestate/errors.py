"""Errors a user can cause.

Every problem with the user's input (a file, a channel, an option) raises
:class:`InputError`, a :class:`ValueError` subclass whose message is one line
naming the file, the channel and the problem.  The CLI catches it once and exits
with code 2; any other exception is a bug.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input: the message is one line naming the source, channel and problem."""

    def __init__(self, problem: str, *, source: str | None = None, channel: str | None = None):
        self.problem = problem
        self.source = source
        self.channel = channel
        parts = []
        if source:
            parts.append(str(source))
        if channel:
            parts.append(f"channel '{channel}'")
        prefix = ": ".join(parts)
        message = f"{prefix}: {problem}" if prefix else problem
        super().__init__(" ".join(message.split()))


class ForcestateWarning(UserWarning):
    """Suspicious but usable data or a weakly supported result."""
