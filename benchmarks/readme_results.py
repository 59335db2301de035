"""Write the README's results table from the committed bench: benchmarks/results/table1-cpu/bench.json.

    python benchmarks/readme_results.py          # rewrites the README's section between its markers
    python benchmarks/readme_results.py --check  # exit 1 if the README's section differs (a test runs this)

The section is generated, never edited by hand: the numbers are whatever the bench measured, with
their CIs, final beside best (`ilflow_hub.bench.report.headline`).
"""

import json
import sys
from pathlib import Path

from ilflow_hub.bench.planner import plan
from ilflow_hub.bench.config import load_protocol
from ilflow_hub.bench.report import headline

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks" / "results" / "table1-cpu"
BEGIN = "<!-- results: written by benchmarks/readme_results.py from benchmarks/results/table1-cpu/bench.json -->"
END = "<!-- /results -->"


def section() -> str:
    report = json.loads((BENCH / "bench.json").read_text())
    planned = len(plan(load_protocol(BENCH / "protocol.toml")))
    done = len(report["trials"])
    lines = [BEGIN,
             f"`ilflow bench benchmarks/protocols/table1-cpu.toml` ({done} of its {planned} trials finished so far; "
             "rerunning the command with `--out benchmarks/results/table1-cpu` runs the rest): normalized true "
             "return, IQM over seeds with 95% stratified-bootstrap CIs. `final`: the mean of the last 3 "
             "evaluations; `best`: the policy `best/` selected by the learned return (the latest for `bco`, which "
             "learns no reward; for `sac-env`, a standard SAC on the env reward with the same preset and budget, "
             "picked by env return and scored on other seeds). One seed has no CI. IL-flOw's rows are the trained "
             "actor; `policy train` acts with its slow average by default, whose rows (`contrast (ema-0.0001)`) "
             "are in bench.md. The paper's column is its "
             "return over its own expert's. Per trial and more: "
             "[`bench.md`](benchmarks/results/table1-cpu/bench.md).", "",
             *headline(report), END]
    return "\n".join(lines)


def main() -> int:
    readme = ROOT / "README.md"
    text = readme.read_text()
    if BEGIN not in text or END not in text:
        print(f"{readme}: no results markers", file=sys.stderr)
        return 1
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    new = head + section() + tail
    if "--check" in sys.argv[1:]:
        if new != text:
            print(f"{readme}: the results section is not what {BENCH / 'bench.json'} gives; run "
                  "python benchmarks/readme_results.py", file=sys.stderr)
            return 1
        return 0
    readme.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
