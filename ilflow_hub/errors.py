"""The one error type users see.

Every failure that is the user's to fix (a missing file, a bad value, a dataset that
breaks the spec, an unknown Hub repo) is raised as an :class:`IlflowError` whose
message is one line naming the thing and the problem. The CLI prints it on stderr and
exits non-zero; set ``ILFLOW_DEBUG=1`` to see the traceback instead.
"""

from __future__ import annotations


class IlflowError(Exception):
    """A user-facing error: one line that names the file or value and what is wrong."""

    exit_code = 1


class SpecError(IlflowError):
    """A dataset or artifact does not conform to its spec; carries every violation."""

    def __init__(self, where: str, violations: list[str]):
        self.where = where
        self.violations = list(violations)
        first = violations[0] if violations else "invalid"
        more = f" (and {len(violations) - 1} more)" if len(violations) > 1 else ""
        super().__init__(f"{where}: {first}{more}")


class HubError(IlflowError):
    """The Hub (or the local cache standing in for it) could not give what was asked."""
