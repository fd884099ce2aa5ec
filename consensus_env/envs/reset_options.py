"""The one check of ``reset(options=...)`` shared by every env of the package.

Gymnasium and PettingZoo leave unknown reset options to the environment, and
their conformance batteries probe ``reset`` with a dummy option
(``{"options": 1}``) that a conforming env must accept.  Here an unknown key is
accepted and ignored, but never silently: :func:`check_reset_options` emits a
:class:`UserWarning` that names the env, the unknown keys and the accepted
ones, once per key and per env instance (a misspelt option is then visible,
and a long run is not flooded).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, MutableSet, Sequence
from typing import Any

__all__ = ["check_reset_options", "warned_keys"]


def check_reset_options(
    env: str,
    options: Mapping[str, Any] | None,
    accepted: Sequence[str] = (),
    warned: MutableSet[str] | None = None,
) -> dict[str, Any]:
    """Validate ``reset(options=...)``; return its accepted entries as a new ``dict``.

    Parameters
    ----------
    env : str
        What is being reset, for the message (e.g. ``"GainTuning-v0"``).
    options : mapping or None
        The options given; ``None`` and ``{}`` mean none.
    accepted : sequence of str
        The option names ``env`` understands (empty: it takes none).
    warned : mutable set of str, optional
        The keys already warned about by this env instance; updated in place.
        A key in it is dropped without a new warning.  ``None``: warn every time.

    Returns
    -------
    dict
        The entries of ``options`` whose key is in ``accepted``.

    Raises
    ------
    TypeError
        ``options`` is not a mapping or ``None``.

    Warns
    -----
    UserWarning
        ``options`` has a key outside ``accepted`` (not yet in ``warned``);
        the key is ignored.
    """
    if options is None:
        return {}
    where = f"{env} reset(options=...)"
    if not isinstance(options, Mapping):
        raise TypeError(f"{where}: options must be a dict or None, found {type(options).__name__}")
    unknown = [k for k in options if k not in accepted]
    fresh = sorted(
        (repr(k) for k in unknown if warned is None or repr(k) not in warned),
    )
    if fresh:
        if warned is not None:
            warned.update(fresh)
        takes = f"accepted: {sorted(accepted)}" if accepted else "it accepts none"
        warnings.warn(
            f"{where}: ignoring unknown option(s) {', '.join(fresh)}; {takes}",
            UserWarning,
            stacklevel=3,
        )
    return {k: v for k, v in options.items() if k in accepted}


def warned_keys(env: object) -> set[str]:
    """The set of reset-option keys ``env`` has already warned about (created on first use)."""
    seen = vars(env).get("_warned_reset_options")
    if seen is None:
        seen = vars(env)["_warned_reset_options"] = set()
    return seen
