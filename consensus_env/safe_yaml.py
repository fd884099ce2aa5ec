"""The one YAML reader of scenario, hyperparameter and sweep files.

PyYAML's ``safe_load`` builds only plain data (no tag runs code) but keeps the
last of two equal keys in a mapping without a word, so a file that says
``preset:`` twice, or ``n_timesteps:`` twice, would silently run something
else than its reader meant. :func:`load_yaml_unique` is ``safe_load`` with
repeated keys refused; it is the only YAML entry point of the package.
"""

from __future__ import annotations

from typing import Any

__all__ = ["load_yaml_unique"]


def load_yaml_unique(text: str, what: str = "YAML file") -> Any:
    """``yaml.safe_load`` of ``text`` that refuses a key repeated in any mapping.

    Parameters
    ----------
    text : str
        The YAML document.
    what : str
        What the document is, for the error message (``"scenario file"``,
        ``"hyperparameter file runs/ppo.yml"``, ...).

    Returns
    -------
    Any
        The plain data (dicts, lists, str, int, float, bool, None).

    Raises
    ------
    ValueError
        A key appears twice in one mapping (the message names it and its line).
    yaml.YAMLError
        The text is not valid YAML (callers turn it into their own ``ValueError``).
    """
    import yaml

    class UniqueKeyLoader(yaml.SafeLoader):
        pass

    def construct(loader: yaml.SafeLoader, node: yaml.MappingNode) -> dict[Any, Any]:
        seen = set()
        for key_node, _ in node.value:
            key = loader.construct_object(key_node, deep=True)
            if key in seen:
                raise ValueError(
                    f"{what}: key {key!r} appears twice (line {key_node.start_mark.line + 1})"
                )
            seen.add(key)
        return loader.construct_mapping(node, deep=True)

    UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, construct)
    return yaml.load(text, Loader=UniqueKeyLoader)  # a SafeLoader subclass: no tags run code
