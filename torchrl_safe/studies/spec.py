"""A study: a grid of training runs, written as a YAML (or a plain mapping) and checked before anything runs.

The spec's keys:

- `name`: the study's name (default: the spec file's stem).
- `preset`: the `TrainConfig` preset every trial starts from (default `omnisafe`;
  `omnisafe_offpolicy` for an off-policy `algo`, `cvpo` for cvpo, as `train` does).
- `base`: `TrainConfig` fields every trial shares (the names `train --set` takes).
- `grid`: field -> list of values; the trials are their cartesian product (without a
  `grid`, the base config runs over the seeds). Or a list
  of such mappings, for sweeps one field at a time: the trials are then the union of
  their products (a setting two of them share is run in each, under each one's name).
  A grid mapping may hold `seeds`: the seeds of its points, in place of the spec's.
- `zip`: field -> list of values that move together (one axis of the product, for
  example `steps_per_epoch` with the matching `total_steps`); or a list of such groups.
- `seeds`: a list of seeds (default `[0]`), each in [0, 2**32 - 1] (the seeds numpy takes, so
  `train` runs them); every grid point runs each one (but those of a grid with its own `seeds`).
- `order`: the order of the trials, the order a sweep starts them in: `points_first` (the
  default: each grid point with each of its seeds, then the next point) or `seeds_first`
  (every point with its first seed, then every point with its second, and so on: with
  compute cut short, one seed of every point comes before a second seed of any).
- `resources`: per trial, `cpu` (default 1) and `gpu` (default 0, a fraction allowed).
- `max_failures`: how often a failed trial is retried from its last checkpoint (default 2).

Every trial's config is built here, so an unknown key or field, a bad value, an
empty list or two trials with the same name are refused before anything runs,
naming the key. The number of trials is computed from the lists' lengths before any
is built: a spec of more than `max_trials` (default `MAX_TRIALS`, 10,000) is refused,
saying how many it makes. `load_spec` refuses a key given twice in one mapping (YAML
and JSON would keep the last silently).

Trial names come from the values that vary, then the seed (`cost_limit=25,seed=0`), so
no two trials share a run directory. A name longer than `NAME_MAX` (100) characters
keeps the whole `field=value` pairs that fit, then `~` and a hash of all the values, then
the seed (`actor_lr=0.0003,...,gamma=0.99~<12 hex digits>,seed=0`): it fits any file
system, the seeds of one grid point share it, and `study.json` holds the full values.
Names of `NAME_MAX` characters or fewer are the values themselves, as before.

Examples:
    >>> spec = StudySpec.from_dict({"base": {"env": "SafetyPointGoal1-v0", "total_steps": 40000},
    ...                             "grid": {"cost_limit": [25, 50]}, "seeds": [0, 1]}, name="limits")
    >>> [t.name for t in spec.trials()]
    ['cost_limit=25,seed=0', 'cost_limit=25,seed=1', 'cost_limit=50,seed=0', 'cost_limit=50,seed=1']
    >>> spec.trials()[2].config.cost_limit, spec.trials()[2].config.total_steps
    (50.0, 40000)
    >>> by_seed = StudySpec.from_dict({"grid": [{"cost_limit": [25, 50]}, {"cost_limit": [75], "seeds": [0, 1, 2]}],
    ...                                "seeds": [0, 1], "order": "seeds_first"}, name="by_seed")
    >>> [t.name for t in by_seed.trials()]  # doctest: +NORMALIZE_WHITESPACE
    ['cost_limit=25,seed=0', 'cost_limit=50,seed=0', 'cost_limit=75,seed=0', 'cost_limit=25,seed=1',
     'cost_limit=50,seed=1', 'cost_limit=75,seed=1', 'cost_limit=75,seed=2']
    >>> StudySpec.from_dict({"grid": {"cost_limt": [25]}}, name="typo")
    Traceback (most recent call last):
    ...
    ValueError: grid: 'cost_limt' is not a config field (torchrl-safe train --help lists them).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from ..recipes.config import SEED_MAX, TrainConfig, config_from, field_names, renamed_fields
from ..recipes.registry import default_preset, get_algorithm

__all__ = ["StudySpec", "Trial", "load_spec", "MAX_TRIALS", "NAME_MAX", "SEED_MAX"]

_KEYS = ("name", "preset", "base", "grid", "zip", "seeds", "order", "resources", "max_failures")
#: The values of the spec key `order` (the first is the default).
ORDERS = ("points_first", "seeds_first")
_RESOURCES = ("cpu", "gpu")
#: The most trials a spec may make unless the caller accepts more (`sweep --max-trials`).
MAX_TRIALS = 10_000
#: The longest trial name made of the values alone; longer ones are cut and hashed (see the module docstring).
NAME_MAX = 100


@dataclass(frozen=True)
class Trial:
    """One run of a study: its name (its run directory's), the values it sweeps, its seed and config."""

    name: str
    values: dict[str, Any]
    seed: int
    config: TrainConfig

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "values": dict(self.values), "seed": self.seed, "config": self.config.to_dict()}


def _mapping(data: Any, key: str) -> dict[str, Any]:
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ValueError(f"{key} must be a mapping of config field -> value, got {type(data).__name__}.")
    return dict(data)


def _value_list(values: Any, key: str) -> list[Any]:
    if not isinstance(values, (list, tuple)):
        raise ValueError(f"{key} must be a list of values, got {values!r}.")
    if not values:
        raise ValueError(f"{key} is an empty list: a study needs at least one value.")
    return list(values)


def _check_field(name: Any, key: str) -> str:
    if not isinstance(name, str) or name not in field_names():
        raise ValueError(f"{key}: {name!r} is not a config field (torchrl-safe train --help lists them).")
    if name == "seed":
        raise ValueError(f"{key}: seed is not swept here: list the seeds under `seeds:`.")
    return name


def _label(value: Any) -> str:
    """A value as it appears in a trial name: short, and only characters safe in a path."""
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        text = str(int(value))
    elif isinstance(value, (list, tuple)):
        text = "x".join(_label(v) for v in value)
    else:
        text = str(value)
    return re.sub(r"[^A-Za-z0-9.+-]", "_", text)


def _trial_name(point: Mapping[str, Any], seed: int) -> str:
    """`field=value,...,seed=N`; past `NAME_MAX` characters, the pairs that fit, `~` and a hash of all of them."""
    values = ",".join(f"{k}={_label(v)}" for k, v in point.items())
    seed_part = f"seed={seed}"
    name = f"{values},{seed_part}" if values else seed_part
    if len(name) <= NAME_MAX:
        return name
    digest = hashlib.sha256(values.encode()).hexdigest()[:12]
    room = NAME_MAX - len(f"seed={SEED_MAX}") - len(digest) - 2  # "~" and ","; one prefix for every seed
    cut = values.rfind(",", 0, room + 1)  # whole pairs only, unless the first alone is too long
    return f"{values[:cut] if cut > 0 else values[:room]}~{digest},{seed_part}"


@dataclass
class StudySpec:
    """A checked study spec (see the module docstring); `trials()` lists its runs in order."""

    name: str
    preset: str | None = None
    base: dict[str, Any] = field(default_factory=dict)
    grid: list[dict[str, list[Any]]] = field(default_factory=lambda: [{}])
    zip: list[dict[str, list[Any]]] = field(default_factory=list)
    seeds: list[int] = field(default_factory=lambda: [0])
    grid_seeds: list[list[int] | None] = field(default_factory=lambda: [None])
    order: str = ORDERS[0]
    resources: dict[str, float] = field(default_factory=lambda: {"cpu": 1, "gpu": 0})
    max_failures: int = 2

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], name: str | None = None,
                  max_trials: int | None = MAX_TRIALS) -> "StudySpec":
        """Check a spec's mapping; every error names the key.

        A spec of more than `max_trials` trials is refused before they are built
        (None: no limit, for a study already accepted).
        """
        if max_trials is not None and (not isinstance(max_trials, int) or isinstance(max_trials, bool)
                                       or max_trials < 1):
            raise ValueError(f"max_trials must be an integer >= 1 (or None: no limit), got {max_trials!r}.")
        if not isinstance(data, Mapping):
            raise ValueError(f"a study spec is a mapping with keys {', '.join(_KEYS)}; got {type(data).__name__}.")
        unknown = [k for k in data if k not in _KEYS]
        if unknown:
            raise ValueError(f"unknown study key {unknown[0]!r}: the keys are {', '.join(_KEYS)}.")
        study_name = data.get("name", name)
        if not isinstance(study_name, str) or not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*", study_name):
            raise ValueError(f"name must be letters, digits, '.', '_' or '-', got {study_name!r}.")
        base = renamed_fields(_mapping(data.get("base"), "base"))
        for key in base:
            _check_field(key, "base")
        grids = data.get("grid")
        grids = [grids] if grids is None or isinstance(grids, Mapping) else grids
        if not isinstance(grids, list) or not grids:
            raise ValueError("grid must be a mapping of field -> list (or a non-empty list of such mappings).")
        grid_seeds = [_seeds(g.get("seeds"), "grid.seeds") if isinstance(g, Mapping) and "seeds" in g else None
                      for g in grids]
        grid = [{_check_field(k, "grid"): _value_list(v, f"grid.{k}")
                 for k, v in renamed_fields(_mapping(g, "grid")).items() if k != "seeds"} for g in grids]
        if "grid" in data and not all(grid):
            raise ValueError("grid has an empty mapping: name at least one field (or leave grid out to run the "
                             "base config over the seeds).")
        groups = data.get("zip") or []
        groups = [groups] if isinstance(groups, Mapping) else groups
        if not isinstance(groups, list):
            raise ValueError("zip must be a mapping of field -> list (or a list of such mappings).")
        zips = []
        for g, group in enumerate(groups):
            group = {_check_field(k, "zip"): _value_list(v, f"zip.{k}")
                     for k, v in renamed_fields(_mapping(group, "zip")).items()}
            lengths = {k: len(v) for k, v in group.items()}
            if len(set(lengths.values())) > 1:
                raise ValueError(f"zip: the lists of one group move together and must have one length, got {lengths}.")
            if group:
                zips.append(group)
        for g in grid:
            swept = [*g, *(k for z in zips for k in z)]
            for key in swept:
                if swept.count(key) > 1 or key in base:
                    where = "base and a sweep" if key in base else "two sweeps"
                    raise ValueError(f"{key} is set in {where}: give each field one place.")
        seeds = _seeds(data.get("seeds", [0]), "seeds")
        order = data.get("order", ORDERS[0])
        if order not in ORDERS:
            raise ValueError(f"order must be one of {', '.join(ORDERS)}, got {order!r}.")
        resources = _mapping(data.get("resources"), "resources")
        for key, value in resources.items():
            if key not in _RESOURCES:
                raise ValueError(f"resources: unknown resource {key!r} (cpu, gpu).")
            if not isinstance(value, (int, float)) or isinstance(value, bool) or value < 0 or not math.isfinite(value):
                raise ValueError(f"resources.{key} must be a number >= 0, got {value!r}.")
        resources = {"cpu": 1, "gpu": 0, **resources}
        if resources["cpu"] <= 0:
            raise ValueError(f"resources.cpu must be > 0, got {resources['cpu']!r}.")
        max_failures = data.get("max_failures", 2)
        if not isinstance(max_failures, int) or isinstance(max_failures, bool) or max_failures < 0:
            raise ValueError(f"max_failures must be an integer >= 0, got {max_failures!r}.")
        preset = data.get("preset")
        if preset is not None and not isinstance(preset, str):
            raise ValueError(f"preset must be a preset's name, got {preset!r}.")
        spec = cls(name=study_name, preset=preset, base=base, grid=grid, zip=zips, seeds=list(seeds),
                   grid_seeds=grid_seeds, order=order, resources=resources, max_failures=max_failures)
        if max_trials is not None and spec.num_trials > max_trials:
            raise ValueError(f"the spec makes {spec.num_trials:,} trials, more than the limit of {max_trials:,}: "
                             f"shrink the grid, or accept it with --max-trials {spec.num_trials} "
                             f"(max_trials= from Python).")
        spec.trials()  # every trial's config is checked now
        return spec

    def to_dict(self) -> dict[str, Any]:
        """The spec as plain data (`from_dict` reads it back)."""
        data = {"name": self.name, "preset": self.preset, "base": dict(self.base),
                "grid": [{**g, **({"seeds": list(s)} if s is not None else {})}
                         for g, s in zip(self.grid, self._grid_seeds()) if g],
                "zip": [dict(g) for g in self.zip],
                "seeds": list(self.seeds), "resources": dict(self.resources), "max_failures": self.max_failures}
        if not data["grid"]:  # the base config over the seeds
            del data["grid"]
        if self.order != ORDERS[0]:  # a spec of the default order reads as it did before the key
            data["order"] = self.order
        return data

    def _grid_seeds(self) -> list[list[int] | None]:
        """Each grid's own seeds (None: the spec's)."""
        return list(self.grid_seeds) + [None] * (len(self.grid) - len(self.grid_seeds))

    @property
    def swept_fields(self) -> list[str]:
        """The fields that vary between trials, in the grids' order, then the zip groups'."""
        fields = [k for g in self.grid for k in g] + [k for g in self.zip for k in g]
        return list(dict.fromkeys(fields))

    @property
    def num_trials(self) -> int:
        """How many trials the spec makes, from its lists' lengths (none is built)."""
        zipped = math.prod(len(next(iter(g.values()))) for g in self.zip)
        return sum(math.prod(len(v) for v in g.values()) * len(s if s is not None else self.seeds)
                   for g, s in zip(self.grid, self._grid_seeds())) * zipped

    def points(self) -> list[dict[str, Any]]:
        """The grid points: for each grid, the cartesian product of its lists and the zip groups."""
        return [point for point, _ in self._point_seeds()]

    def _point_seeds(self) -> list[tuple[dict[str, Any], list[int]]]:
        """Each grid point with its seeds (its grid's, else the spec's)."""
        zips = [[dict(zip(g, row)) for row in zip(*g.values())] for g in self.zip]
        points = []
        for grid, seeds in zip(self.grid, self._grid_seeds()):
            axes = [[{k: v} for v in values] for k, values in grid.items()] + zips
            points += [({k: v for part in combo for k, v in part.items()}, seeds if seeds is not None else self.seeds)
                       for combo in itertools.product(*axes)]
        return points

    def _runs(self) -> list[tuple[dict[str, Any], int]]:
        """The (grid point, seed) pairs in the spec's `order`."""
        pairs = self._point_seeds()
        if self.order == "points_first":
            return [(point, seed) for point, seeds in pairs for seed in seeds]
        rounds = max(len(seeds) for _, seeds in pairs)
        return [(point, seeds[r]) for r in range(rounds) for point, seeds in pairs if r < len(seeds)]

    def trials(self) -> list[Trial]:
        """Every trial: each grid point with each of its seeds, in the spec's `order`, named from the values
        that vary."""
        trials, names = [], set()
        for point, seed in self._runs():
            values = {**self.base, **point, "seed": seed}
            algo = values.get("algo", TrainConfig.algo)
            preset = self.preset or default_preset(algo)
            try:
                cfg, _ = config_from(preset, values)
            except ValueError as err:
                where = ", ".join(f"{k}={v!r}" for k, v in point.items()) or "base"
                raise ValueError(f"the trial {where} (seed {seed}): {err}") from None
            _check_names(cfg)
            name = _trial_name(point, seed)
            if name in names:
                raise ValueError(f"two trials would share the name {name!r}: give the values distinct labels.")
            names.add(name)
            trials.append(Trial(name=name, values=point, seed=seed, config=cfg))
        return trials


def _seeds(values: Any, key: str) -> list[int]:
    """A checked list of seeds: distinct integers in [0, SEED_MAX]."""
    seeds = _value_list(values, key)
    if any(not isinstance(s, int) or isinstance(s, bool) or not 0 <= s <= SEED_MAX for s in seeds) \
            or len(set(seeds)) < len(seeds):
        raise ValueError(f"{key} must be distinct integers in [0, 2**32 - 1] (numpy's seeds), got {seeds}.")
    return list(seeds)


def _check_names(cfg: TrainConfig) -> None:
    """An unknown algorithm or task is refused now, not when its trial starts."""
    from ..envs.registry import resolve_task

    get_algorithm(cfg.algo)
    try:
        resolve_task(cfg.env)
    except ValueError as err:
        raise ValueError(f"env: {err}") from None


class _DuplicateKey(ValueError):
    """A mapping of the spec file gives one key twice."""


def _unique_pairs(pairs: list[tuple[str, Any]], path: Path) -> dict[str, Any]:
    """`json.loads`' object_pairs_hook: a mapping, refusing a key given twice."""
    seen = set()
    for key, _ in pairs:
        if key in seen:
            raise _DuplicateKey(f"{path}: the key {key!r} is given twice in one mapping (JSON would keep the "
                                "last silently): give it once.")
        seen.add(key)
    return dict(pairs)


def _unique_key_loader(yaml, path: Path):
    """PyYAML's SafeLoader, refusing a key given twice in one mapping (at any depth), naming it and its lines."""

    class UniqueKeyLoader(yaml.SafeLoader):
        def construct_mapping(self, node, deep=False):
            if isinstance(node, yaml.MappingNode):
                seen: dict[Any, int] = {}  # key -> its line
                for key_node, _ in node.value:
                    if key_node.tag == "tag:yaml.org,2002:merge":  # `<<:` merges; its keys may be overridden
                        continue
                    key = self.construct_object(key_node, deep=True)
                    line = key_node.start_mark.line + 1
                    try:
                        given = key in seen
                    except TypeError:  # an unhashable key: the SafeLoader refuses it itself
                        continue
                    if given:
                        raise _DuplicateKey(f"{path}: the key {key!r} is given twice in one mapping (lines "
                                            f"{seen[key]} and {line}; YAML would keep the last silently): "
                                            "give it once.")
                    seen[key] = line
            return super().construct_mapping(node, deep=deep)

    return UniqueKeyLoader


def load_spec(path: str | Path, max_trials: int | None = MAX_TRIALS) -> StudySpec:
    """Read and check a study spec: YAML (`.yaml`, `.yml`, needs PyYAML, the `[sweep]` extra) or JSON (`.json`).

    A key given twice in one mapping is refused (naming it); `max_trials` is `StudySpec.from_dict`'s.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no study spec at {path}.")
    text = path.read_text()
    if path.suffix == ".json":
        try:
            data = json.loads(text, object_pairs_hook=lambda pairs: _unique_pairs(pairs, path))
        except _DuplicateKey:
            raise
        except ValueError as err:
            raise ValueError(f"{path} is not valid JSON ({err}).") from None
    elif path.suffix in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:
            raise ValueError("reading a YAML spec needs PyYAML: pip install 'torchrl-safe[sweep]'.") from None
        try:
            data = yaml.load(text, Loader=_unique_key_loader(yaml, path))
        except yaml.YAMLError as err:
            raise ValueError(f"{path} is not valid YAML ({str(err).splitlines()[0]}).") from None
    else:
        raise ValueError(f"a study spec is a .yaml, .yml or .json file, got {path.name}.")
    return StudySpec.from_dict(data if data is not None else {}, name=path.stem, max_trials=max_trials)
