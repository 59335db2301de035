"""Record evaluation rollouts and learning curves to one Rerun file, ``RUN/rollouts.rrd``.

Entity layout (stable; tests and users rely on it). ``<episode>`` is the name given to
:meth:`RolloutRecorder.begin_episode`, e.g. ``eval_010000/ep_3``; its parent
(``eval_010000``) is the *round* it belongs to and gets its own tab in the viewer::

    rollouts                                    view coordinates: right-handed, z up
    rollouts/<episode>                          static offset: episode k of a round sits
                                                k·spacing along world y, side by side
    rollouts/<episode>/bodies/<body>            Transform3D per step (simulator pose)
    rollouts/<episode>/bodies/<body>/<geom>     static shape in the body frame (see scene.py)
    rollouts/<episode>/reward/env               Scalars per step: the env's reward
    rollouts/<episode>/reward/learned           Scalars per step: the learned reward
    rollouts/<episode>/h                        Scalars per step: the noise level h chosen
    rollouts/<episode>/return/env               Scalars per step: cumulative env return
    rollouts/<episode>/return/learned           Scalars per step: cumulative learned return
    curves/<metric>                             Scalars per evaluation, e.g. curves/true_return

Timelines: ``step`` is time within an episode (step k shows the state after k env steps;
the rewards and h at k are those of the k-th transition); ``env_steps`` is training
progress, used by the learning curves only. Entities whose values were never given
(a run without a learned reward, an env without h) are not written.

Per-step data is buffered and sent column-wise when the episode ends, so a 1000-step
rollout costs a few milliseconds of logging. The file is written under a temporary
name beside the destination and renamed into place by :meth:`RolloutRecorder.close`:
a run that crashes leaves no ``rollouts.rrd`` behind.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ilflow_hub.atomic import published_mode, check_free
from ilflow_hub.errors import IlflowError
from ilflow_hub.viz.scene import Scene, scene_for

STEP = "step"
ENV_STEPS = "env_steps"
ROLLOUTS = "rollouts"
CURVES = "curves"

_SERIES = {  # entity (relative to the episode) → (legend suffix, colour)
    "reward/env": ("env reward", (31, 119, 180)),
    "reward/learned": ("learned reward", (255, 127, 14)),
    "h": ("h", (44, 160, 44)),
    "return/env": ("env return", (31, 119, 180)),
    "return/learned": ("learned return", (255, 127, 14)),
}


@dataclass
class _Round:
    """The episodes sharing a parent path: one viewer tab, laid out side by side."""

    episodes: list[str] = field(default_factory=list)
    spacing: float = 0.0  # metres between neighbouring episodes along world y
    lo: np.ndarray | None = None  # box around the episodes' bodies at the start, for the camera
    hi: np.ndarray | None = None
    tracked: str | None = None  # the body the camera follows (first episode's root body)
    series: set[str] = field(default_factory=set)  # per-step series some episode has, e.g. "h"

    def include(self, lo: np.ndarray, hi: np.ndarray) -> None:
        self.lo = lo if self.lo is None else np.minimum(self.lo, lo)
        self.hi = hi if self.hi is None else np.maximum(self.hi, hi)


@dataclass
class _Episode:
    """Per-step values of the episode being recorded, sent when it ends."""

    name: str
    group: _Round
    scene: Scene | None
    steps: list[int] = field(default_factory=list)
    snapshots: list[np.ndarray] = field(default_factory=list)
    env_reward: list[float] = field(default_factory=list)
    learned_reward: list[float] = field(default_factory=list)
    h: list[float] = field(default_factory=list)

    def add_pose(self, step: int, env: Any) -> None:
        self.steps.append(step)
        if self.scene is not None:
            self.snapshots.append(self.scene.snapshot(env))


class RolloutRecorder:
    """Write evaluation rollouts and learning curves to a Rerun ``.rrd`` file.

    Args:
        path: destination file, usually ``RUN/rollouts.rrd``; published at :meth:`close`.
        env_id: the gymnasium env id, shown as the recording's name.
        application_id: Rerun application id (the viewer keeps one layout per id).
        overwrite: replace an existing file at ``path`` instead of refusing.

    Use as a context manager, or call :meth:`close` (publish) or :meth:`abort` (discard)::

        with RolloutRecorder(run / "rollouts.rrd", "Hopper-v5") as rec:
            obs, _ = env.reset(seed=0)
            rec.begin_episode(env, "eval_010000/ep_0")
            for t in range(1, 1001):
                obs, r, term, trunc, _ = env.step(policy(obs))
                rec.log_step(t, env, env_reward=r)
                if term or trunc:
                    break
            rec.log_learning_curve(10_000, true_return=812.0)
    """

    def __init__(
        self, path: str | os.PathLike, env_id: str, *, application_id: str = "ilflow", overwrite: bool = False
    ):
        self.path = check_free(path, overwrite=overwrite, what="recording")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        os.close(fd)
        self._tmp = Path(tmp)
        self._rec = rr.RecordingStream(application_id)
        self._rec.save(self._tmp)
        self._rec.send_recording_name(env_id)
        self._rec.log(ROLLOUTS, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._episode: _Episode | None = None
        self._rounds: dict[str, _Round] = {}  # in the order first seen
        self._curves: list[str] = []
        self._open = True

    # ── episodes ──────────────────────────────────────────────────────

    def begin_episode(self, env: Any, name: str) -> None:
        """Start recording a rollout of ``env`` (just reset) as ``rollouts/<name>``.

        Args:
            env: the gymnasium env (wrapped or not) right after ``reset``; its state is step 0.
            name: a relative entity path such as ``eval_010000/ep_3``, unique in this file;
                episodes sharing a parent form one round (one viewer tab).
        """
        self._require_open()
        self._end_episode()
        name = name.strip("/")
        round_name = name.rpartition("/")[0]
        if not name or (round_name in self._rounds and name in self._rounds[round_name].episodes):
            raise IlflowError(f"episode name {name!r}: must be non-empty and unique within the recording")
        if round_name not in self._rounds:
            self._rounds[round_name] = _Round()
            if round_name:  # a view whose origin is the round looks for its axes there
                self._rec.log(f"{ROLLOUTS}/{round_name}", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        group = self._rounds[round_name]
        scene = scene_for(env)
        root = f"{ROLLOUTS}/{name}"
        self._episode = _Episode(name, group, scene)
        self._episode.add_pose(0, env)
        if scene is not None:
            lo, hi = scene.bounds(env)
            if not group.episodes:
                width, depth, height = hi - lo
                group.spacing = max(1.5 * float(depth), 0.5 * float(max(width, height)), 0.5)
                if scene.root_body is not None:
                    group.tracked = f"{root}/bodies/{scene.root_body}"
            offset = np.array([0.0, len(group.episodes) * group.spacing, 0.0])
            self._rec.log(root, rr.Transform3D(translation=offset), static=True)
            scene.log_shapes(self._rec, f"{root}/bodies")
            group.include(lo + offset, hi + offset)
        group.episodes.append(name)

    def log_step(
        self,
        t: int,
        env: Any,
        *,
        env_reward: float,
        learned_reward: float | None = None,
        h: float | None = None,
    ) -> None:
        """Record the state of ``env`` after ``t`` env steps and the ``t``-th transition's values.

        Args:
            t: env steps taken in this episode so far (1 after the first ``env.step``).
            env: the env just stepped (the one given to :meth:`begin_episode`).
            env_reward: the env's reward for this transition.
            learned_reward: the learned reward for it, if one is being used.
            h: the noise level the agent chose for it, if it chooses one.
        """
        self._require_open()
        if self._episode is None:
            raise IlflowError("log_step called before begin_episode: start each rollout with begin_episode(env, name)")
        episode = self._episode
        episode.add_pose(int(t), env)
        episode.env_reward.append(float(env_reward))
        episode.learned_reward.append(np.nan if learned_reward is None else float(learned_reward))
        episode.h.append(np.nan if h is None else float(h))

    def _end_episode(self) -> None:
        """Send the buffered episode column-wise (one call per entity)."""
        episode, self._episode = self._episode, None
        if episode is None:
            return
        root = f"{ROLLOUTS}/{episode.name}"
        all_steps = rr.TimeColumn(STEP, sequence=episode.steps)
        if episode.scene is not None:
            translations, quaternions = episode.scene.poses(np.stack(episode.snapshots))  # (T + 1, B, 3 | 4)
            for b, body in enumerate(episode.scene.body_names):
                self._rec.send_columns(
                    f"{root}/bodies/{body}",
                    indexes=[all_steps],
                    columns=rr.Transform3D.columns(translation=translations[:, b], quaternion=quaternions[:, b]),
                )
        # Step 0 is the reset state: no transition, so the per-step series start at 1.
        transition_steps = episode.steps[1:]
        env_reward, learned_reward = np.asarray(episode.env_reward), np.asarray(episode.learned_reward)
        series = {
            "reward/env": env_reward,
            "reward/learned": learned_reward,
            "h": np.asarray(episode.h),
            "return/env": np.cumsum(env_reward),
            "return/learned": np.cumsum(learned_reward),
        }
        short = episode.name.rpartition("/")[2]
        for entity, values in series.items():
            if not transition_steps or np.isnan(values).all():
                continue
            legend, color = _SERIES[entity]
            path = f"{root}/{entity}"
            self._rec.log(path, rr.SeriesLines(names=f"{short} {legend}", colors=[color]), static=True)
            self._rec.send_columns(
                path,
                indexes=[rr.TimeColumn(STEP, sequence=transition_steps)],
                columns=rr.Scalars.columns(scalars=values),
            )
            episode.group.series.add(entity)

    # ── training progress ─────────────────────────────────────────────

    def log_learning_curve(self, env_steps: int, **metrics: float | None) -> None:
        """Record evaluation metrics at ``env_steps`` as ``curves/<metric>`` (None values are skipped).

        Args:
            env_steps: training env steps taken when the evaluation ran.
            **metrics: e.g. ``true_return=812.0, learned_return=-35.1, normalized_return=0.79, mean_h=0.4``.
        """
        self._require_open()
        for metric, value in metrics.items():
            if value is None:
                continue
            path = f"{CURVES}/{metric}"
            if metric not in self._curves:
                self._curves.append(metric)
                self._rec.log(path, rr.SeriesLines(names=metric), static=True)
            self._rec.send_columns(
                path,
                indexes=[rr.TimeColumn(ENV_STEPS, sequence=[int(env_steps)])],
                columns=rr.Scalars.columns(scalars=[float(value)]),
            )

    # ── publishing ────────────────────────────────────────────────────

    def close(self) -> Path:
        """Send the last episode and the layout, finish the file and move it to ``path``."""
        self._require_open()
        self._end_episode()
        self._rec.send_blueprint(_blueprint(self._rounds, self._curves))
        self._rec.flush()
        self._rec.disconnect()
        self._open = False
        os.chmod(self._tmp, published_mode(directory=False))  # mkstemp's file is 0600: follow the umask
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Stop recording and delete the unfinished file; ``path`` is left untouched."""
        if not self._open:
            return
        self._open = False
        self._episode = None
        self._rec.disconnect()
        with contextlib.suppress(FileNotFoundError):
            self._tmp.unlink()

    def _require_open(self) -> None:
        if not self._open:
            raise IlflowError(f"recording {self.path} is already closed")

    def __enter__(self) -> RolloutRecorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


# The 3D camera looks at a round from the front left and above, so that a row of episodes
# along y is seen at an angle instead of end-on, and follows the first episode's root body
# (a hopper leaves any fixed frame within a few seconds).
_EYE_DIRECTION = np.array([0.5, -1.0, 0.35]) / np.linalg.norm([0.5, -1.0, 0.35])


def _bodies_view(origin: str, group: _Round, episodes: list[str]) -> rrb.Spatial3DView:
    """The 3D view of one round, framed on where its bodies start."""
    eye = None
    if group.lo is not None and group.hi is not None:
        centre = (group.lo + group.hi) / 2
        radius = max(float(np.linalg.norm(group.hi - group.lo)) / 2, 0.5)
        eye = rrb.EyeControls3D(
            position=centre + 2.5 * radius * _EYE_DIRECTION, look_target=centre, tracking_entity=group.tracked
        )
    return rrb.Spatial3DView(
        origin=origin,
        contents=[f"+ $origin/{e}/bodies/**" for e in episodes],
        name="bodies",
        line_grid=rrb.LineGrid3D(visible=True),
        eye_controls=eye,
    )


def _blueprint(rounds: dict[str, _Round], curves: list[str]) -> rrb.Blueprint:
    """The viewer layout: a tab per round (3D bodies beside reward, h and return plots), then learning curves."""
    tabs: list[rrb.Container | rrb.View] = []
    for round_name, group in rounds.items():
        origin = f"{ROLLOUTS}/{round_name}" if round_name else ROLLOUTS
        short = [e.rpartition("/")[2] for e in group.episodes]
        plots = [  # only what some episode has: an expert's evaluation has no learned reward or h
            rrb.TimeSeriesView(origin=origin, contents=[f"+ $origin/{e}/{kind}/**" for e in short], name=title)
            for kind, title in (("reward", "reward per step"), ("h", "chosen h"), ("return", "cumulative return"))
            if any(series.partition("/")[0] == kind for series in group.series)
        ]
        bodies = _bodies_view(origin, group, short)
        tabs.append(rrb.Horizontal(bodies, rrb.Vertical(*plots), column_shares=[3, 2], name=round_name or ROLLOUTS))
    if curves:
        views = [rrb.TimeSeriesView(origin=f"{CURVES}/{m}", name=m) for m in curves]
        tabs.append(rrb.Grid(*views, name="learning curves (timeline env_steps)"))
    if not tabs:
        return rrb.Blueprint(rrb.TimePanel(timeline=STEP))
    timeline = STEP if rounds else ENV_STEPS
    latest_round = len(rounds) - 1 if rounds else 0
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=latest_round), rrb.TimePanel(timeline=timeline))
