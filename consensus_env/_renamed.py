"""Old public names kept for one release, each with a ``DeprecationWarning``."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any


def renamed_attributes(module: str, renames: dict[str, tuple[str, Any]]) -> Callable[[str], Any]:
    """A module ``__getattr__`` (PEP 562) serving ``old -> (new name, value)``.

    Reading an old name warns that it was renamed (naming the new one) and
    returns the value; any other missing name raises ``AttributeError``.
    """

    def __getattr__(name: str) -> Any:
        if name in renames:
            new, value = renames[name]
            warnings.warn(
                f"{module}.{name} is renamed {new}; the old name will be removed",
                DeprecationWarning,
                stacklevel=2,
            )
            return value
        raise AttributeError(f"module {module!r} has no attribute {name!r}")

    return __getattr__
