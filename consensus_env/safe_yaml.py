"""The one YAML reader of scenario, hyperparameter and sweep files.

PyYAML's ``safe_load`` builds only plain data (no tag runs code) but keeps the
last of two equal keys in a mapping without a word, so a file that says
``preset:`` twice, or ``n_timesteps:`` twice, would silently run something
else than its reader meant. :func:`load_yaml_unique` is ``safe_load`` with
repeated keys refused; it is the only YAML entry point of the package.

Aliases are bounded: a YAML alias (``*a``) repeats the node it names, so a
few hundred bytes of nested aliases ("billion laughs") expand to billions of
nodes.  The document is first *composed* (a graph whose aliases share their
node, linear in the text), the size of its expansion is counted on that graph
(each node's size once, memoised), and a document whose expansion passes
:data:`MAX_EXPANDED_NODES` nodes, or whose aliases recurse, is refused before
any value is built or printed.  Merge keys (``<<: *base``) work as in
``safe_load``; a key repeated among a mapping's own keys is still refused,
while a key that overrides a merged one is the point of a merge.
:func:`excerpt` keeps the values quoted in error messages short.
"""

from __future__ import annotations

from typing import Any

__all__ = ["MAX_EXPANDED_NODES", "excerpt", "load_yaml_unique"]

#: The most nodes (mappings, sequences, scalars; aliases counted expanded)
#: a document may hold.  Scenario, hyperparameter and sweep files hold
#: hundreds; a document past this bound is refused.
MAX_EXPANDED_NODES = 100_000

_MERGE_TAG = "tag:yaml.org,2002:merge"


def excerpt(value: Any, limit: int = 80) -> str:
    """``repr(value)`` cut to about ``limit`` characters, saying how long it was.

    Only a prefix is rendered (a huge nested value is never turned into a
    string whole).
    """
    text = _bounded_repr(value, limit + 1)
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({type(value).__name__}, shown in part)"


def _bounded_repr(value: Any, limit: int) -> str:
    import reprlib

    r = reprlib.Repr()
    r.maxlevel, r.maxdict, r.maxlist, r.maxtuple, r.maxset = 3, 8, 8, 8, 8
    r.maxstring, r.maxother, r.maxlong = max(limit, 20), max(limit, 20), max(limit, 20)
    return r.repr(value)


def _expanded_size(root: Any, what: str) -> int:
    """Nodes of ``root`` with every alias expanded, counted on the shared graph.

    Raises
    ------
    ValueError
        Recursive aliases, or more than :data:`MAX_EXPANDED_NODES` nodes.
    """
    import yaml

    sizes: dict[int, int] = {}
    on_path: set[int] = set()
    # Iterative post-order walk (a deep document must not exhaust the stack).
    stack: list[tuple[Any, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        if done:
            on_path.discard(key)
            if isinstance(node, yaml.SequenceNode):
                kids = node.value
            elif isinstance(node, yaml.MappingNode):
                kids = [n for pair in node.value for n in pair]
            else:
                kids = []
            total = 1 + sum(sizes[id(k)] for k in kids)
            if total > MAX_EXPANDED_NODES:
                raise ValueError(
                    f"{what}: the document expands to more than {MAX_EXPANDED_NODES} nodes "
                    f"(nested aliases near line {node.start_mark.line + 1}); refused"
                )
            sizes[key] = total
            continue
        if key in sizes:
            continue
        if key in on_path:
            raise ValueError(
                f"{what}: an alias refers to a node that contains it "
                f"(line {node.start_mark.line + 1}); recursive documents are refused"
            )
        on_path.add(key)
        stack.append((node, True))
        if isinstance(node, yaml.SequenceNode):
            stack.extend((k, False) for k in reversed(node.value))
        elif isinstance(node, yaml.MappingNode):
            stack.extend((k, False) for pair in reversed(node.value) for k in reversed(pair))
    return sizes[id(root)]


def load_yaml_unique(text: str, what: str = "YAML file") -> Any:
    """``yaml.safe_load`` of ``text`` that refuses a repeated key and a huge expansion.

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
        A key appears twice in one mapping (the message names it and its
        line), the aliases recurse, or the document expands to more than
        :data:`MAX_EXPANDED_NODES` nodes.
    yaml.YAMLError
        The text is not valid YAML (callers turn it into their own ``ValueError``).
    """
    import yaml

    class UniqueKeyLoader(yaml.SafeLoader):
        pass

    def construct(loader: yaml.SafeLoader, node: yaml.MappingNode) -> dict[Any, Any]:
        seen = set()
        for key_node, _ in node.value:
            if key_node.tag == _MERGE_TAG:
                continue  # ``<<``: merged keys may be overridden (SafeLoader flattens them)
            key = loader.construct_object(key_node, deep=True)
            if key in seen:
                raise ValueError(
                    f"{what}: key {excerpt(key)} appears twice "
                    f"(line {key_node.start_mark.line + 1})"
                )
            seen.add(key)
        return loader.construct_mapping(node, deep=True)

    UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, construct)
    loader = UniqueKeyLoader(text)  # a SafeLoader subclass: no tags run code
    try:
        node = loader.get_single_node()  # composed: aliases share their node
        if node is None:
            return None
        _expanded_size(node, what)
        return loader.construct_document(node)
    finally:
        loader.dispose()
