"""The check of ``benchmarks/locomotion.py`` (run it with ``.venv/bin/python -m pytest benchmarks``;
the product's suite, ``tests/``, imports nothing from ``benchmarks/``)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

from ilflow_hub.sac.config import preset

SCRIPT = Path(__file__).parent / "locomotion.py"


def load_benchmark():
    spec = importlib.util.spec_from_file_location("locomotion_benchmark", SCRIPT)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return bench


def test_rows_are_labelled_by_the_sac_settings_they_trained_with(tmp_path):
    """The benchmark keys its rows by design: a fixed-alpha run must not land on the learned-alpha row."""
    bench = load_benchmark()
    (tmp_path / "checkpoint").mkdir()
    state = tmp_path / "checkpoint" / "state.json"

    def label(**changes):
        state.write_text(json.dumps({"config": preset("cpu").replace(**changes).to_dict()}))
        return bench.sac_label(tmp_path, "custom")

    assert label(gamma=0.99, buffer_size=300_000, learning_starts=256) == ""  # set by policy train, labelled apart
    assert label(alpha=0.5) == ""  # the start of a learned temperature
    assert label(autotune_alpha=False, alpha=0.1) == ", alpha 0.1 fixed"
    assert label(tau=0.01, batch_size=512) == ", batch_size 512, tau 0.01"
    state.write_text(json.dumps({"config": preset("paper").replace(gamma=0.99).to_dict()}))
    assert bench.sac_label(tmp_path, "paper") == ", preset paper"  # compared with its own preset
    state.unlink()
    assert bench.sac_label(tmp_path, "cpu") == "" and bench.sac_label(tmp_path, "paper") == ", preset paper"


def test_the_results_hold_only_the_products_forms():
    """Rows and trap margins of forms that were ruled out live in research/, not in the benchmark's results."""
    from ilflow_hub.reward.shaping import FORMS

    results = json.loads((Path(__file__).parent / "results" / "locomotion.json").read_text())
    for env, entry in results["envs"].items():
        assert {r["design"].split(",")[0] for r in entry["ilflow"]} <= set(FORMS), env
        assert {k.split(",")[0] for k in entry["trap_margin"]} <= set(FORMS), env
    assert load_benchmark().product_margins({"audit": {"forms": {"contrast": {"trap_margin": 1.0},
                                                                  "paper, w=1": {"trap_margin": 0.4},
                                                                  "ratio": {"trap_margin": 0.98}}}}) \
        == {"contrast": 1.0, "paper, w=1": 0.4}
