"""Sweep files: parsing, validation, expansion into runs, deterministic run ids.

A sweep file is YAML (read with ``consensus_env.safe_yaml.load_yaml_unique``: safe,
repeated keys refused) with the top-level keys

``name`` (str, optional)
    Label of the sweep; the default results folder is ``results/sweeps/<name>``.
``defaults`` (mapping, optional)
    Keys applied to every run; a sub-mapping named after a kind
    (``montecarlo:``, ``train_eval:``, ``verify:``) applies to runs of that
    kind only.  A grid point or an explicit run overrides them.
``grid`` (mapping of key -> list, optional)
    The cartesian product of the lists, in file order (the last key varies
    fastest).  Keys may be dotted (``evaluation.episodes``) to reach into a
    nested mapping.
``runs`` (list of mappings, optional)
    Explicit runs, appended after the grid points.

At least one of ``grid`` and ``runs`` is required.  Every run has a ``kind``:

``montecarlo``
    :func:`consensus_env.sim.dynamics.simulate` on a scenario: keys ``scenario``,
    ``sigma`` (override), ``gain`` (number, ``"k_star"`` or ``"small_gain"``),
    ``paths``, ``horizon``, ``dt``, ``seed``.
``train_eval``
    :func:`training.learners.sb3.train` then :func:`training.evaluate.evaluate` of the
    trained policy against ``k*`` on common-random-number episodes: the
    :class:`~training.learners.sb3.TrainConfig` fields ``algo``, ``env_id``,
    ``scenario``, ``total_timesteps``, ``budget_seconds``, ``seed``,
    ``hyperparams``, ``n_envs``, ``checkpoint_every``, ``eval_every``,
    ``eval_episodes``; ``sigma`` (scenario override); and ``evaluation``, a
    mapping with ``episodes``, ``seed``, ``epsilon`` and ``baselines``
    (``"k_star"``: only k*; ``"all"``: every baseline of
    :func:`training.compare.run.baselines`).
``verify``
    :func:`consensus_env.verify.run_verification`: keys ``quick``, ``seed``.

Every kind also takes ``num_cpus`` and ``num_gpus``: the Ray resources of the
task (they do not enter the run id).  Unknown keys are rejected with the list
of valid keys; values are checked for type.  Whether a scenario *name*
exists is not checked here: a run with a bad scenario fails at run time and is
recorded as failed, and the sweep goes on.

Run ids are ``<readable>-<hash>``: the readable part lists the kind and the
values of the keys that vary across the sweep's runs of that kind, the hash is the first 10 hex
digits of the SHA-256 of the run's canonical JSON (resource keys excluded),
so the same parameters always give the same id and folder.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["KINDS", "Run", "SweepSpec", "load_sweep", "parse_sweep"]

_NUMBER = (int, float)
_OPT_INT = (int, type(None))
_OPT_NUMBER = (int, float, type(None))
_STR_OR_MAP = (str, dict)

#: Keys every kind accepts (resources do not change results: not hashed).
_COMMON = {"kind": (str,), "num_cpus": _NUMBER, "num_gpus": _NUMBER}
_RESOURCE_KEYS = ("num_cpus", "num_gpus")

_EVALUATION_KEYS = {
    "episodes": (int,),
    "seed": (int,),
    "epsilon": _NUMBER,
    "baselines": (str,),
}

#: Valid keys and accepted types per kind.
KINDS: dict[str, dict[str, tuple[type, ...]]] = {
    "montecarlo": {
        "scenario": _STR_OR_MAP,
        "sigma": _OPT_NUMBER,
        "gain": (int, float, str),
        "paths": (int,),
        "horizon": _NUMBER,
        "dt": _NUMBER,
        "seed": (int,),
    },
    "train_eval": {
        "algo": (str,),
        "env_id": (str, type(None)),
        "scenario": _STR_OR_MAP,
        "sigma": _OPT_NUMBER,
        "total_timesteps": _OPT_INT,
        "budget_seconds": _OPT_NUMBER,
        "seed": (int,),
        "hyperparams": (str, type(None)),
        "n_envs": _OPT_INT,
        "checkpoint_every": (int,),
        "eval_every": (int,),
        "eval_episodes": (int,),
        "evaluation": (dict,),
    },
    "verify": {"quick": (bool,), "seed": (int,)},
}

#: Defaults filled in per kind (so that ids do not change when a default is written out).
DEFAULTS: dict[str, dict[str, Any]] = {
    "montecarlo": {
        "scenario": "ring10",
        "sigma": None,
        "gain": "k_star",
        "paths": 1000,
        "horizon": 10.0,
        "dt": 0.01,
        "seed": 0,
    },
    "train_eval": {
        "algo": "ppo",
        "env_id": None,
        "scenario": "ring10",
        "sigma": None,
        "total_timesteps": 20_000,
        "budget_seconds": None,
        "seed": 0,
        "hyperparams": None,
        "n_envs": None,
        "checkpoint_every": 10**12,
        "eval_every": 0,
        "eval_episodes": 16,
        "evaluation": {"episodes": 200, "seed": 1_000_000, "epsilon": 1e-2, "baselines": "k_star"},
    },
    "verify": {"quick": True, "seed": 0},
}

_TOP_KEYS = ("name", "defaults", "grid", "runs")


@dataclass(frozen=True)
class Run:
    """One run of a sweep.

    Attributes
    ----------
    run_id : str
        Deterministic id (folder name under the results folder).
    kind : str
        ``"montecarlo"``, ``"train_eval"`` or ``"verify"``.
    params : dict
        Every parameter of the run, defaults filled in (``kind`` excluded).
    num_cpus, num_gpus : float
        Ray resources of the task.
    label : dict
        The parameters that vary across the sweep (for tables and plots).
    """

    run_id: str
    kind: str
    params: dict[str, Any]
    num_cpus: float = 1.0
    num_gpus: float = 0.0
    label: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "run_id": self.run_id,
            "kind": self.kind,
            "params": self.params,
            "num_cpus": self.num_cpus,
            "num_gpus": self.num_gpus,
            "label": self.label,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Run:
        """Inverse of :meth:`to_dict`."""
        return cls(
            run_id=data["run_id"],
            kind=data["kind"],
            params=dict(data["params"]),
            num_cpus=float(data["num_cpus"]),
            num_gpus=float(data["num_gpus"]),
            label=dict(data["label"]),
        )


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep: its name, its runs in order, and the file it came from.

    ``source`` is the validated YAML mapping; :meth:`point_run` builds the run
    of any point of its grid (a search samples points instead of expanding
    the whole grid).
    """

    name: str
    runs: tuple[Run, ...]
    source: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def grid(self) -> dict[str, list[Any]]:
        """The grid of the file (key -> list of values), empty when it has none."""
        return dict(self.source.get("grid") or {})

    def point_run(self, point: Mapping[str, Any]) -> Run:
        """The run of the grid point ``point`` (grid key -> one value).

        Its parameters are the file's defaults with ``point`` applied, as for
        the grid expansion; its label is ``point`` and its id is built like
        every run id (so the same point always gives the same folder).

        Raises
        ------
        ValueError
            A key that is not a grid key, or an invalid value.
        """
        unknown = sorted(set(point) - set(self.grid))
        if unknown:
            raise ValueError(
                f"sweep point: unknown key(s) {unknown}; the grid keys are {sorted(self.grid)}"
            )
        one = parse_sweep(
            {
                "name": self.name,
                "defaults": self.source.get("defaults") or {},
                "grid": {k: [point[k]] for k in self.grid if k in point},
            }
        )
        run = one.runs[0]
        label = {k: point[k] for k in self.grid if k in point}
        return Run(
            _run_id(run.kind, run.params, label),
            run.kind,
            run.params,
            run.num_cpus,
            run.num_gpus,
            label,
        )


def _bad(where: str, expected: str, found: Any) -> ValueError:
    return ValueError(f"sweep file: {where}: expected {expected}, found {found!r}")


def _set_dotted(target: dict[str, Any], key: str, value: Any) -> None:
    head, _, rest = key.partition(".")
    if not rest:
        target[head] = value
        return
    sub = target.get(head)
    sub = dict(sub) if isinstance(sub, dict) else {}
    _set_dotted(sub, rest, value)
    target[head] = sub


def _check_types(where: str, data: Mapping[str, Any], schema: Mapping[str, tuple]) -> None:
    unknown = sorted(set(data) - set(schema))
    if unknown:
        raise ValueError(
            f"sweep file: {where}: unknown key(s) {unknown}; valid keys are {sorted(schema)}"
        )
    for key, value in data.items():
        types = schema[key]
        ok = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
        if not ok:
            names = " or ".join("null" if t is type(None) else t.__name__ for t in types)
            raise _bad(f"{where}: {key}", names, value)


def _resolve(where: str, raw: Mapping[str, Any]) -> tuple[str, dict[str, Any], dict[str, float]]:
    """Validate one merged run; return its kind, full params and resources."""
    kind = raw.get("kind")
    if kind not in KINDS:
        raise _bad(f"{where}: kind", f"one of {sorted(KINDS)}", kind)
    schema = {**_COMMON, **KINDS[kind]}
    _check_types(where, raw, schema)
    params = copy.deepcopy(DEFAULTS[kind])
    for key, value in raw.items():
        if key in _COMMON:
            continue
        if key == "evaluation":
            _check_types(f"{where}: evaluation", value, _EVALUATION_KEYS)
            params["evaluation"] = {**params["evaluation"], **value}
        else:
            params[key] = value
    if kind == "train_eval" and params["evaluation"]["baselines"] not in ("k_star", "all"):
        found = params["evaluation"]["baselines"]
        raise _bad(f"{where}: evaluation.baselines", "'k_star' or 'all'", found)
    if kind == "montecarlo" and isinstance(params["gain"], str):
        if params["gain"] not in ("k_star", "small_gain"):
            raise _bad(f"{where}: gain", "a number, 'k_star' or 'small_gain'", params["gain"])
    resources = {"num_cpus": 1.0, "num_gpus": 0.0}
    for key in _RESOURCE_KEYS:
        if key in raw:
            if raw[key] < 0:
                raise _bad(f"{where}: {key}", "a number >= 0", raw[key])
            resources[key] = float(raw[key])
    return kind, params, resources


def _canonical(kind: str, params: Mapping[str, Any]) -> str:
    return json.dumps({"kind": kind, **params}, sort_keys=True, separators=(",", ":"))


def _slug(value: Any) -> str:
    if isinstance(value, float):
        text = f"{value:g}"
    elif isinstance(value, dict):
        text = "dict"
    else:
        text = str(value)
    return re.sub(r"[^A-Za-z0-9.]+", "_", text).strip("_") or "x"


def _flat(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and key == "evaluation":
            out.update(_flat(value, f"{name}."))
        else:
            out[name] = value
    return out


def _run_id(kind: str, params: Mapping[str, Any], label: Mapping[str, Any]) -> str:
    """``<kind>-<varying values>-<hash>`` (see the module docstring)."""
    digest = hashlib.sha256(_canonical(kind, params).encode()).hexdigest()[:10]
    readable = "-".join([kind, *(f"{k.rsplit('.', 1)[-1]}{_slug(v)}" for k, v in label.items())])
    return f"{readable[:60]}-{digest}"


def parse_sweep(data: Any, *, default_name: str = "sweep") -> SweepSpec:
    """Validate a loaded sweep mapping and expand it into runs.

    Parameters
    ----------
    data : mapping
        The YAML document (see the module docstring).
    default_name : str
        Name used when the file has no ``name``.

    Raises
    ------
    ValueError
        Unknown keys, wrong types, empty grid lists, duplicate runs.
    """
    name, defaults, grid, explicit = _top_level(data, default_name)
    merge = _merger(defaults)
    merged = _grid_layers(grid, merge) + _explicit_layers(explicit, merge)
    resolved = [(where, *_resolve(where, raw)) for where, raw in merged]
    return SweepSpec(name=name, runs=_named_runs(resolved), source=copy.deepcopy(dict(data)))


def _top_level(data: Any, default_name: str) -> tuple[str, dict[str, Any], Any, Any]:
    """``(name, defaults, grid, runs)`` of a sweep document, its top level checked."""
    if not isinstance(data, dict):
        raise _bad("top level", "a mapping", type(data).__name__)
    unknown = sorted(set(data) - set(_TOP_KEYS))
    if unknown:
        raise ValueError(
            f"sweep file: unknown top-level key(s) {unknown}; valid keys are {list(_TOP_KEYS)}"
        )
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise _bad("name", "a non-empty string", name)
    defaults = data.get("defaults") or {}
    if not isinstance(defaults, dict):
        raise _bad("defaults", "a mapping", defaults)
    grid = data.get("grid")
    explicit = data.get("runs")
    if grid is None and explicit is None:
        raise ValueError(
            "sweep file: expected a `grid` mapping and/or a `runs` list; found neither"
        )
    return name, defaults, grid, explicit


_Merge = Callable[[dict[str, Any], Callable[[dict[str, Any]], None]], dict[str, Any]]


def _merger(defaults: dict[str, Any]) -> _Merge:
    """``merge(layer, apply)``: a run's raw parameters -- the common defaults, then the
    defaults of the layer's kind (``evaluation`` merged key by key), then ``apply``."""
    per_kind = {k: defaults[k] for k in KINDS if k in defaults}
    for kind, section in per_kind.items():
        if not isinstance(section, dict):
            raise _bad(f"defaults: {kind}", "a mapping", section)
    common = {k: v for k, v in defaults.items() if k not in KINDS}

    def merge(layer: dict[str, Any], apply: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
        run = copy.deepcopy(common)
        kind = layer.get("kind", run.get("kind"))
        for key, value in copy.deepcopy(per_kind.get(kind, {})).items():
            _set_dotted(run, key, {**run.get(key, {}), **value} if key == "evaluation" else value)
        apply(run)
        return run

    return merge


def _grid_layers(grid: Any, merge: _Merge) -> list[tuple[str, dict[str, Any]]]:
    """``(where, raw parameters)`` of each grid point, in file order (the Cartesian product)."""
    if grid is None:
        return []
    if not isinstance(grid, dict) or not grid:
        raise _bad("grid", "a non-empty mapping of key -> list", grid)
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise _bad(f"grid: {key}", "a non-empty list", values)
    keys = list(grid)
    merged = []
    for i, combo in enumerate(itertools.product(*(grid[k] for k in keys))):
        point = dict(zip(keys, combo, strict=True))

        def put(run: dict[str, Any], point: dict[str, Any] = point) -> None:
            for key, value in point.items():
                _set_dotted(run, key, value)

        merged.append((f"grid point {i}", merge(point, put)))
    return merged


def _explicit_layers(explicit: Any, merge: _Merge) -> list[tuple[str, dict[str, Any]]]:
    """``(where, raw parameters)`` of each explicit run (``evaluation`` merged key by key)."""
    if explicit is None:
        return []
    if not isinstance(explicit, list) or not explicit:
        raise _bad("runs", "a non-empty list of mappings", explicit)
    merged = []
    for i, item in enumerate(explicit):
        if not isinstance(item, dict):
            raise _bad(f"runs[{i}]", "a mapping", item)

        def put(run: dict[str, Any], item: dict[str, Any] = item) -> None:
            for key, value in copy.deepcopy(item).items():
                if key == "evaluation" and isinstance(value, dict):
                    value = {**run.get("evaluation", {}), **value}
                run[key] = value

        merged.append((f"runs[{i}]", merge(item, put)))
    return merged


def _named_runs(
    resolved: list[tuple[str, str, dict[str, Any], dict[str, Any]]],
) -> tuple[Run, ...]:
    """The runs, each labelled by the parameters that vary among the runs of its kind."""
    flats = [{"kind": kind, **_flat(params)} for _, kind, params, _ in resolved]
    varying: dict[str, list[str]] = {}
    for kind in dict.fromkeys(f["kind"] for f in flats):
        same = [f for f in flats if f["kind"] == kind]
        varying[kind] = [
            k
            for k in dict.fromkeys(k for f in same for k in f)
            if k != "kind" and len({json.dumps(f.get(k), sort_keys=True) for f in same}) > 1
        ]
    runs: list[Run] = []
    seen: dict[str, str] = {}
    for (where, kind, params, res), flat in zip(resolved, flats, strict=True):
        label = {k: flat.get(k) for k in varying[kind]}
        run_id = _run_id(kind, params, label)
        if run_id in seen:
            raise ValueError(f"sweep file: {where} repeats {seen[run_id]} (same parameters)")
        seen[run_id] = where
        runs.append(Run(run_id, kind, params, res["num_cpus"], res["num_gpus"], label))
    return tuple(runs)


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and parse a sweep YAML file (``load_yaml_unique``: safe, repeated keys refused).

    Raises
    ------
    FileNotFoundError
        No such file.
    ValueError
        Invalid YAML or an invalid sweep (see :func:`parse_sweep`).
    """
    from training.hyperparams import read_yaml_file

    path = Path(path)
    bad = "sweep file {path} is not valid YAML: {exc}"
    data = read_yaml_file(path, "sweep file", malformed=bad)
    return parse_sweep(data, default_name=path.stem)
