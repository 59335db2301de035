"""The trained actor against its averages, per finished policy-train trial of a bench.

    .venv/bin/python research/probes/averaged_actor_finals.py benchmarks/results/table1-cpu [METHOD]

For every finished trial of METHOD (default contrast): the bench's final and best (bench.json,
bench normalization) of the trained actor and of each averaged actor, and from the run's log the
evaluations from the first one without a fall on (the run "walks") at which the actor fell in at
least half of its episodes (a collapse), per actor.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(bench: Path, method: str) -> None:
    report = json.loads((bench / "bench.json").read_text())
    rows = []
    for t in report["trials"]:
        if t["method"] != method or not t.get("averaged_actors"):
            continue
        evals = [json.loads(line) for line in (bench / t["run"] / "metrics.jsonl").read_text().splitlines()
                 if '"kind": "eval"' in line]
        evals = [e for e in evals if e["step"] <= t["steps"]]

        def collapses(falls: list[int], episodes: int) -> list[int]:
            walks = next((i for i, f in enumerate(falls) if f == 0), None)
            return [evals[i]["step"] for i in range(len(falls)) if walks is not None and i > walks
                    and falls[i] >= episodes / 2]

        episodes = evals[0]["episodes"]
        actors = [("trained", t["final"]["normalized"], t["best"]["normalized"],
                   collapses([e["terminated"] for e in evals], episodes))]
        for i, a in enumerate(t["averaged_actors"]):
            actors.append((f"ema {a['rate']:g}", a["final"]["normalized"], a["best"]["normalized"],
                           collapses([e["ema"][i]["terminated"] for e in evals], episodes)))
        rows.append((t["env"], t["seed"], actors))
    print(f"| trial | " + " | ".join(f"{name} final / best (collapses)" for name, *_ in rows[0][2]) + " |")
    print("|---|" + "---|" * len(rows[0][2]))
    for env, seed, actors in sorted(rows):
        cells = [f"{final:.2f} / {best:.2f} ({', '.join(f'{s // 1000}k' for s in c) or '—'})"
                 for _, final, best, c in actors]
        print(f"| {env} seed {seed} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2] if len(sys.argv) > 2 else "contrast")
