"""The workflows from Python, without the command line: the three lines of the README (*From Python*, also in docs/commands.md), on a tiny simulation."""

from __future__ import annotations

import json

import pytest

from trackcmp.workflows import Comparison, compare
from trackcmp.workflows.sources import has_command


def test_a_comparison_from_python_in_three_lines(tmp_path):
    if not has_command("simulate"):
        pytest.skip("the simulator (`trackcmp simulate`) is not available")
    said = []
    done = compare(frames=24, trackers="persistence,static", out=tmp_path / "rep", cache=tmp_path / "cache",
                   bootstrap=0, gif=False, progress=False, echo=said.append)
    assert isinstance(done, Comparison) and done.name == "intersection"
    assert set(done.results["trackers"]) == {"persistence", "static"}
    assert done.results_path == tmp_path / "rep" / "results.json"
    assert json.loads(done.results_path.read_text())["trackers"].keys() == done.results["trackers"].keys()
    assert done.report["html"].is_file() and done.report["markdown"].is_file()
    assert any(line.startswith("simulating: trackcmp simulate intersection") for line in said)
    assert said[-1].startswith("evaluated persistence, static on ")
    # Again: the cached simulation is used, and an explicit out holding a report needs overwrite.
    with pytest.raises(ValueError, match="--overwrite"):
        compare(frames=24, trackers="static", out=tmp_path / "rep", cache=tmp_path / "cache", echo=said.append)
    again = compare(frames=24, trackers="static", out=tmp_path / "rep", cache=tmp_path / "cache", bootstrap=0, gif=False,
                    progress=False, overwrite=True, echo=said.append)
    assert again.sequence == done.sequence and any("using cached simulation" in line for line in said)


def test_a_bad_scenario_is_a_clear_error_before_anything_is_simulated(tmp_path):
    with pytest.raises(ValueError, match="unknown scenario 'nowhere'"):
        compare(scenario="nowhere", out=tmp_path / "rep", cache=tmp_path / "cache", echo=lambda line: None)
    assert not (tmp_path / "cache").exists()
