"""A bench protocol: the TOML file that names a grid of trials, read and checked in one place.

A protocol holds the grid (``envs`` × ``methods`` × ``demos`` × ``seeds`` × ``steps`` ×
``preset``) at the top level, or as several ``[[grid]]`` tables whose keys override the top
level's (their trials are the union), and the settings every trial shares::

    envs = ["Hopper-v5", "Walker2d-v5"]
    methods = ["contrast", "sac-env"]
    demos = [10]
    seeds = [0, 1, 2]
    steps = 300000
    preset = "cpu"
    eval_episodes = 10       # the settings: a rerun into the same --out must keep them
    reward_epochs = 1000
    record_every = 300000    # policy train's recording: the first and last evaluation's policies only
    firl_pace = "authors"    # firl-fkl trials' pace: authors or short (baseline train --pace)
    act_with = "trained"     # IL-flOw trials' actor (policy train --act-with); the averages are rows anyway
    bootstrap_reps = 2000    # the report's resamples per CI (not a setting: a rerun may change it)
    [sac]                    # optional: SACConfig fields changed in every trial's preset
    critic_layer_norm = true

    [[data]]                 # optional: a cell's demos or reward by path or Hub id
    env = "Hopper-v5"
    demos = 10
    dataset = "user/hopper-demos@main"

Every mistake is one :class:`~ilflow_hub.errors.IlflowError` naming the file and the key,
raised before anything is written.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ilflow_hub.bench.stats import BOOTSTRAP_REPS
from ilflow_hub.errors import IlflowError

SAC_ENV = "sac-env"  # expert train's SAC (classic: discounted, infinite-horizon) on the env's reward: the reference at the same budget
REWARD_METHODS = ("contrast", "paper")  # IL-flOw reward forms (policy train --form): ours, and the paper's
BASELINE_METHODS = ("gaifo", "firl-fkl", "bco")  # baseline train --method: from the demos alone
FIRL_PACES = ("authors", "short")  # the names of baselines.firl.PACES (without importing torch to read a protocol)
OURS = "contrast"  # the method the report compares with every other (probability of improvement)
GRID_KEYS = ("envs", "methods", "demos", "seeds", "steps", "preset")
SETTING_KEYS = ("eval_every", "eval_episodes", "record_every", "reward_epochs", "data_seed", "firl_pace", "act_with",
                "sac")
TOP_KEYS = ("name", *GRID_KEYS, *SETTING_KEYS, "bootstrap_reps", "grid", "data")
# SAC fields a protocol's [sac] table may not set: each trainer sets them itself (the discount of
# each method, the horizon mode, the warm-up and buffer rules every method shares)
SAC_OWNED = ("gamma", "finite_horizon", "learning_starts", "buffer_size")
DATA_KEYS = ("env", "demos", "dataset", "reward")


def methods() -> tuple[str, ...]:
    """The methods a protocol may name: :data:`REWARD_METHODS`, :data:`BASELINE_METHODS` and ``sac-env``.

    Named here, not read from the reward package's list of forms: a bench fits its cells'
    rewards with ``reward train``'s default flows, which these two forms read, and a
    protocol must keep meaning what it meant when the forms beside them change.
    """
    return (*REWARD_METHODS, *BASELINE_METHODS, SAC_ENV)


@dataclass(frozen=True)
class Grid:
    """One block of the grid; its trials are the product of its lists."""

    envs: tuple[str, ...]
    methods: tuple[str, ...]
    demos: tuple[int, ...]
    seeds: tuple[int, ...]
    steps: tuple[int, ...]
    preset: tuple[str, ...]


@dataclass(frozen=True)
class Settings:
    """What every trial of a bench shares; recorded in ``OUT/protocol.json`` and kept by a rerun."""

    eval_every: int | None = None  # None: each trial's steps // 10
    eval_episodes: int = 10
    # IL-flOw trials: env steps between the policies policy train records in rollouts.rrd
    # (None: its default, steps // 5). It always records the first and the last evaluation's,
    # so record_every = steps keeps the recording to those two.
    record_every: int | None = None
    reward_epochs: int = 1000  # the paper's
    data_seed: int = 0  # demos of a cell reset with data_seed + i; its reward fits with this seed
    firl_pace: str = "authors"  # firl-fkl trials' pace (baseline train --pace; baselines.firl.PACES)
    # IL-flOw trials' actor (policy train --act-with): the trained one, so that a row is the learner's
    # own; the averages it tracks are reported beside it as rows of their own (contrast (ema-R)). Not
    # policy train's default (ema-0.0001), and the default of benches run before the setting existed.
    act_with: str = "trained"
    # SACConfig fields every trial's preset is changed by ([sac]; a variant of the learner, e.g.
    # critic_layer_norm = true, measured as a bench of its own against the defaults' bench)
    sac: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in SETTING_KEYS}


@dataclass(frozen=True)
class DataSource:
    """A cell's demos or reward given by path or Hub id instead of collected and fitted here."""

    env: str
    demos: int
    dataset: str | None = None
    reward: str | None = None


@dataclass(frozen=True)
class Protocol:
    """A checked protocol: where it came from, its grid blocks, its settings and given data."""

    path: Path
    name: str
    grids: tuple[Grid, ...]
    settings: Settings = Settings()
    data: tuple[DataSource, ...] = field(default_factory=tuple)
    bootstrap_reps: int = BOOTSTRAP_REPS

    def source(self, env: str, demos: int) -> DataSource | None:
        return next((d for d in self.data if d.env == env and d.demos == demos), None)


class _Reader:
    """Type checks that name the file and the key (``grid[2].seeds``)."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, key: str, message: str) -> IlflowError:
        return IlflowError(f"{self.path}: {key}: {message}")

    def unknown(self, table: dict, known: tuple[str, ...], where: str = "") -> None:
        for key in table:
            if key not in known:
                raise IlflowError(f"{self.path}: unknown key {where}{key!r}; known keys: {', '.join(known)}")

    def integer(self, key: str, value, low: int = 0) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise self.fail(key, f"must be an integer >= {low}, got {value!r}")
        return value

    def string(self, key: str, value) -> str:
        if not isinstance(value, str) or not value:
            raise self.fail(key, f"must be a non-empty string, got {value!r}")
        return value

    def values(self, key: str, value, kind: str) -> tuple:
        """A scalar or a non-empty list of ``kind`` (``str`` or ``int``), without repeats."""
        items = value if isinstance(value, list) else [value]
        if not items:
            raise self.fail(key, "must not be empty")
        low = 1 if key.endswith("steps") or key.endswith("demos") else 0
        checked = tuple(self.string(key, v) if kind == "str" else self.integer(key, v, low) for v in items)
        if len(set(checked)) != len(checked):
            raise self.fail(key, f"lists a value twice: {list(checked)}")
        return checked


def load_protocol(path: str | Path) -> Protocol:
    """Read and check the protocol at ``path`` (see the module docstring for its keys)."""
    path = Path(path)
    if not path.is_file():
        raise IlflowError(f"{path}: no such protocol file")
    try:
        raw = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise IlflowError(f"{path}: not a valid TOML file ({e})") from e
    read = _Reader(path)
    read.unknown(raw, TOP_KEYS)
    known_methods = methods()
    top = {k: raw[k] for k in GRID_KEYS if k in raw}
    blocks = raw.get("grid", [{}])
    if not isinstance(blocks, list) or not blocks or not all(isinstance(b, dict) for b in blocks):
        raise read.fail("grid", "must be one or more [[grid]] tables")
    grids = []
    for i, block in enumerate(blocks):
        where = f"grid[{i + 1}]." if "grid" in raw else ""
        read.unknown(block, GRID_KEYS, where)
        merged = {**top, **block}
        missing = [k for k in GRID_KEYS if k not in merged and k != "preset"]
        if missing:
            raise read.fail(where + missing[0], "is required (at the top level or in every [[grid]])")
        key = lambda k: (where if k in block else "") + k  # noqa: E731 - where the value came from
        grid = Grid(envs=read.values(key("envs"), merged["envs"], "str"),
                    methods=read.values(key("methods"), merged["methods"], "str"),
                    demos=read.values(key("demos"), merged["demos"], "int"),
                    seeds=read.values(key("seeds"), merged["seeds"], "int"),
                    steps=read.values(key("steps"), merged["steps"], "int"),
                    preset=read.values(key("preset"), merged.get("preset", "cpu"), "str"))
        for method in grid.methods:
            if method not in known_methods:
                raise read.fail(key("methods"), f"unknown method {method!r}; choose from {', '.join(known_methods)}")
        from ilflow_hub.sac.config import PRESETS

        for preset in grid.preset:
            if preset not in PRESETS:
                raise read.fail(key("preset"), f"unknown SAC preset {preset!r}; choose from {', '.join(PRESETS)}")
        for seed in grid.seeds:
            if seed >= 2**32:
                raise read.fail(key("seeds"), f"seeds are below 2**32, got {seed}")
        grids.append(grid)
    settings = Settings(
        eval_every=read.integer("eval_every", raw["eval_every"], 1) if "eval_every" in raw else None,
        eval_episodes=read.integer("eval_episodes", raw.get("eval_episodes", 10), 1),
        record_every=read.integer("record_every", raw["record_every"], 1) if "record_every" in raw else None,
        reward_epochs=read.integer("reward_epochs", raw.get("reward_epochs", 1000), 1),
        data_seed=read.integer("data_seed", raw.get("data_seed", 0)),
        firl_pace=_firl_pace(read, raw.get("firl_pace", "authors")),
        act_with=_act_with(read, raw.get("act_with", "trained")),
        sac=_sac_overrides(read, raw.get("sac", {})),
    )
    for i, grid in enumerate(grids):  # every trial's last evaluation is at its last step (`final` ends there)
        where = f"grid[{i + 1}]." if "grid" in raw else ""
        for steps in grid.steps:
            every = settings.eval_every or steps // 10
            if every < 1 or steps % every:
                cadence = f"eval_every = {settings.eval_every}" if settings.eval_every else "the default cadence, steps // 10,"
                raise read.fail(where + "steps", f"{steps}: {cadence} does not divide it; a trial's last evaluation "
                                "must be at its last step")
    data = []
    entries = raw.get("data", [])
    if not isinstance(entries, list) or not all(isinstance(d, dict) for d in entries):
        raise read.fail("data", "must be [[data]] tables")
    for i, entry in enumerate(entries):
        where = f"data[{i + 1}]."
        read.unknown(entry, DATA_KEYS, where)
        for k in ("env", "demos"):
            if k not in entry:
                raise read.fail(where + k, "is required")
        source = DataSource(env=read.string(where + "env", entry["env"]),
                            demos=read.integer(where + "demos", entry["demos"], 1),
                            dataset=read.string(where + "dataset", entry["dataset"]) if "dataset" in entry else None,
                            reward=read.string(where + "reward", entry["reward"]) if "reward" in entry else None)
        if (source.dataset is None) == (source.reward is None):
            raise read.fail(where + "dataset", "give a dataset or a reward (one of them)")
        if any(d.env == source.env and d.demos == source.demos for d in data):
            raise read.fail(where + "env", f"{source.env} with {source.demos} demos is given twice")
        # the cell's methods: an entry that names no cell of the grid would be ignored, and a
        # baseline learns from demos, which a reward alone does not give
        uses = {m for g in grids if source.env in g.envs and source.demos in g.demos for m in g.methods} - {SAC_ENV}
        if not uses:
            raise read.fail(where + "env", f"no trial of the grid reads {source.env} with {source.demos} demos")
        baselines = sorted(uses & set(BASELINE_METHODS))
        if source.dataset is None and baselines:
            raise read.fail(where + "reward", f"{', '.join(baselines)} learn from the demos, and this entry names "
                            "only a reward; name its dataset instead (the reward is then fitted here)")
        data.append(source)
    name = read.string("name", raw["name"]) if "name" in raw else path.stem
    reps = read.integer("bootstrap_reps", raw.get("bootstrap_reps", BOOTSTRAP_REPS), 100)
    return Protocol(path=path, name=name, grids=tuple(grids), settings=settings, data=tuple(data), bootstrap_reps=reps)


def _act_with(read: _Reader, value) -> str:
    from ilflow_hub.imitation.config import ACTORS

    actor = read.string("act_with", value)
    if actor not in ACTORS:
        raise read.fail("act_with", f"unknown actor {actor!r}; choose from {', '.join(ACTORS)}")
    return actor


def _firl_pace(read: _Reader, value) -> str:
    pace = read.string("firl_pace", value)
    if pace not in FIRL_PACES:
        raise read.fail("firl_pace", f"unknown pace {pace!r}; choose from {', '.join(FIRL_PACES)}")
    return pace


def _sac_overrides(read: _Reader, table) -> dict:
    """The [sac] table: SACConfig fields (not :data:`SAC_OWNED`) with values a preset accepts."""
    import dataclasses

    from ilflow_hub.sac.config import CPU, SACConfig

    if not isinstance(table, dict):
        raise read.fail("sac", "must be a [sac] table of SAC config fields")
    fields = [f.name for f in dataclasses.fields(SACConfig) if f.name not in SAC_OWNED]
    for key, value in table.items():
        if key in SAC_OWNED:
            raise read.fail(f"sac.{key}", "is set by each method's trainer, not by a protocol")
        if key not in fields:
            raise read.fail(f"sac.{key}", f"unknown SAC config field; known: {', '.join(fields)}")
        try:
            CPU.replace(**{key: value})
        except (IlflowError, TypeError, ValueError) as e:
            raise read.fail(f"sac.{key}", f"{value!r} is not a valid value ({e})") from None
    return dict(table)
