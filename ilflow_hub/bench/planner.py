"""From a protocol to the work it names: data cells (demos + reward) and trials, each a directory.

A bench directory::

    protocol.toml, protocol.json   the protocol as given, and the settings a rerun must keep
    data/ENV/demosN-seedS/         one cell per (env, demo count, data seed), shared by every
        demos/ reward/ cell.json   method and seed that uses it; cell.json: the pins, once done
                                   (reward/ only where an IL-flOw method uses the cell: a baseline
                                   reads the demos alone)
    trials/ENV/METHOD/demosN/PRESET-STEPS/seedK/   an ordinary run directory (policy train's;
                                   a baseline: baseline train's; sac-env: expert train's); sac-env
                                   has no demosN level
    attempts/ID.jsonl              each attempt of a trial or cell: started, failed
    bench.json, bench.md           the report
    iqm.png, profile.png, curves.png   its plots
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass
from pathlib import Path

from ilflow_hub.bench.config import SAC_ENV, Protocol
from ilflow_hub.errors import IlflowError


@dataclass(frozen=True)
class DataCell:
    """Demos collected and a reward fitted once, for every trial of (env, demo count, data seed)."""

    env: str
    demos: int
    seed: int
    dataset: str | None = None  # given by path or Hub id (else collected here)
    reward: str | None = None  # given by path or Hub id (else fitted here)

    @property
    def id(self) -> str:
        return f"data/{self.env}/demos{self.demos}-seed{self.seed}"

    def root(self, out: Path) -> Path:
        return Path(out) / self.id


@dataclass(frozen=True)
class Trial:
    """One run: a method on an env from a demo count (None for sac-env), a seed, a budget, a preset."""

    env: str
    method: str
    demos: int | None
    seed: int
    steps: int
    preset: str
    data: DataCell | None

    @property
    def id(self) -> str:
        demos = "" if self.demos is None else f"/demos{self.demos}"
        return f"{self.env}/{self.method}{demos}/{self.preset}-{self.steps}/seed{self.seed}"

    def root(self, out: Path) -> Path:
        return Path(out) / "trials" / self.id

    def label(self) -> str:
        demos = "" if self.demos is None else f" demos {self.demos}"
        return f"{self.env} {self.method}{demos} seed {self.seed} ({self.preset}, {self.steps} steps)"


def inside(path: str | None, out: Path) -> str | None:
    """``path`` relative to the bench directory when it lies inside it (how cell.json and the
    report record it: they name no paths of the machine the bench ran on)."""
    if path is None or not Path(path).is_absolute():
        return path
    out, resolved = Path(out).resolve(), Path(path).resolve()  # through symlinks, as the bench directory is named
    return str(resolved.relative_to(out)) if resolved.is_relative_to(out) else path


def plan(protocol: Protocol) -> list[Trial]:
    r"""Every trial of the protocol once, in grid order (sac-env trials do not depend on demos).

    Example:
        >>> import tempfile
        >>> from ilflow_hub.bench.config import load_protocol
        >>> path = Path(tempfile.mkdtemp()) / "p.toml"
        >>> _ = path.write_text('envs = "Pendulum-v1"\nmethods = ["contrast", "sac-env"]\ndemos = [3, 10]\n'
        ...                     'seeds = 0\nsteps = 300\n')
        >>> [t.id for t in plan(load_protocol(path))]  # doctest: +NORMALIZE_WHITESPACE
        ['Pendulum-v1/contrast/demos3/cpu-300/seed0', 'Pendulum-v1/sac-env/cpu-300/seed0',
         'Pendulum-v1/contrast/demos10/cpu-300/seed0']
    """
    trials: dict[str, Trial] = {}
    seed = protocol.settings.data_seed
    for grid in protocol.grids:
        for env in grid.envs:
            for demos in grid.demos:
                given = protocol.source(env, demos)
                cell = DataCell(env, demos, seed, dataset=given.dataset if given else None,
                                reward=given.reward if given else None)
                for method in grid.methods:
                    for steps in grid.steps:
                        for preset in grid.preset:
                            for run_seed in grid.seeds:
                                trial = Trial(env, method, None, run_seed, steps, preset, None) if method == SAC_ENV \
                                    else Trial(env, method, demos, run_seed, steps, preset, cell)
                                trials.setdefault(trial.id, trial)
    return list(trials.values())


def select(trials: list[Trial], only: list[str] | None) -> list[Trial]:
    r"""The trials whose id matches one of the glob patterns ``only`` (all of them when ``only`` is empty).

    A pattern that matches no trial is an error naming it: a typo must not run nothing quietly.

    Example:
        >>> t = [Trial("Hopper-v5", "bco", 10, s, 300000, "cpu", None) for s in (0, 1)]
        >>> [x.id for x in select(t, ["*/bco/*/seed1"])]
        ['Hopper-v5/bco/demos10/cpu-300000/seed1']
    """
    if not only:
        return list(trials)
    for pattern in only:
        if not any(fnmatch.fnmatchcase(t.id, pattern) for t in trials):
            example = trials[0].id if trials else "none"
            raise IlflowError(f"--only {pattern!r} matches none of the protocol's {len(trials)} trials "
                              f"(ids look like {example!r})")
    return [t for t in trials if any(fnmatch.fnmatchcase(t.id, pattern) for pattern in only)]
