"""The demo's one error type."""

from __future__ import annotations


class DemoError(RuntimeError):
    """The demo could not run or a mission failed; the message says which part and why."""
