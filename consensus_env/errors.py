"""Exception types shared by the package's argument checks."""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["UnexpectedKeywordError", "unexpected_keyword_text"]


class UnexpectedKeywordError(TypeError, ValueError):
    """An unexpected keyword argument.

    A :class:`TypeError`, as Python raises for a call with an unexpected
    keyword (callers such as TorchRL's ``GymEnv`` drop an optional keyword
    when the env raises it: ``"got an unexpected keyword argument 'frameskip'"``),
    and a :class:`ValueError` for callers that caught the earlier error type.
    A bad *value* of a known argument stays a plain ``ValueError``.
    """


def unexpected_keyword_text(names: Sequence[str]) -> str:
    """Python's wording for ``names``: ``"got an unexpected keyword argument 'x'"``, per name."""
    return "got an " + "; ".join(f"unexpected keyword argument {n!r}" for n in names)
