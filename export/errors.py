"""The export package's errors (`sparc.export.errors`, in the `export/` folder): one base under SparcError.

`ExportError` keeps RuntimeError as a base so existing `except RuntimeError` clauses still catch it;
`sparc-export` turns it into exit code 3 with its message (which names the graph and what to do).
"""

from __future__ import annotations

from sparc.errors import SparcError


class ExportError(SparcError, RuntimeError):
    """An export step failed; the message names the graph and what to do."""
