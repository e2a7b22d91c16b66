"""Options removed from gap after they measured no gain (docs/history.md, "Options removed,
and what they measured"); the code that had them is at commit 92fc029.

A run folder written before the removal stores their fields: at their defaults (the option
off) the folder loads and resumes as before; with any other value it is refused in one line.
"""

from __future__ import annotations

from typing import Any

from gap.errors import GapError

ARCHIVE_COMMIT = "92fc029"  # the parent of the commit that removed them


def drop_removed_fields(values: dict[str, Any], removed: dict[str, Any], kind: str) -> dict:
    """``values`` without the ``removed`` fields (name -> the value that meant off); a removed
    field set to anything else is refused, naming the field and the commit."""
    kept = dict(values)
    for name, off in removed.items():
        if name in kept and kept.pop(name) != off:
            raise GapError(
                f"{kind} field {name} = {values[name]!r} belongs to an option removed from gap"
                f" (it measured no gain); the code that used it is at commit {ARCHIVE_COMMIT}"
            )
    return kept
