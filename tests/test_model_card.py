"""The model card is written from the evaluation rows and the run's history, not by hand."""

from __future__ import annotations

import json
from pathlib import Path

from companion.learning.card import write_card

ROOT = Path(__file__).resolve().parents[1]


def _row(name: str, seed: int | None, reached: bool, collided: bool) -> dict[str, object]:
    return {"scenario": name, "seed": seed, "reached": reached, "collided": collided,
            "time_s": 6.25 if reached else None, "closest_m": 0.5, "path_m": 8.0}


def test_card_counts_outcomes_and_quotes_the_history(tmp_path: Path) -> None:
    evals = {"kinematic": [_row("single-static", None, True, False)],
             "kinematic_random": [_row("random-dense", 0, True, False), _row("random-dense", 1, False, True)],
             "sitl": [_row("head-on", None, True, False)], "sitl_random": [_row("random-dense", 0, False, False)]}
    out = tmp_path / "card.md"
    history = ROOT / "models" / "gnn-72x36-history.json"
    notes = tmp_path / "notes.md"
    notes.write_text("## Hand-written\n\n- kept as written\n")
    write_card(ROOT / "models" / "gnn-72x36.pt", tmp_path, ROOT / "models" / "train-72x36.toml", evals, None,
               "test machine", out, history, notes)
    text = out.read_text()
    assert text.endswith("## Hand-written\n\n- kept as written\n")
    # the shipped model records no device, so the card says it was the CPU, with the config's figures
    assert "test machine, on the CPU" in text and "population of 400 with 80 parents" in text
    assert "of the configured 400 (the run was stopped there)" in text
    assert "random-dense seeds: 1/2 reached the goal (50%), 1 collided" in text
    assert "1/1 reached the goal (100%), 0 collided on the seed scenarios" in text
    assert "| random-dense | 0 | time out | - |" in text and "| head-on |  | goal | 6.2 |" in text
    assert f"Generations: {len(json.loads(history.read_text()))}" in text
    assert "Parameters: 2663" in text
