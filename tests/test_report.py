"""Reports and the evaluate / report / compare commands, end to end on tiny data."""

from __future__ import annotations

import importlib.util
import json
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from trackcmp.cli import app
from trackcmp.evaluation import EvaluationConfig, evaluate, save_results
from trackcmp.geometry import GridGeometry
from trackcmp.report import write_report
from trackcmp.sequence import OBJECT_DTYPE, Sequence, SequenceWriter

from fakes import ConstantTracker, PersistenceTracker

G = GridGeometry.centred(4.0, 0.2)  # 21 x 21


def Last():
    return PersistenceTracker("last-frame")


def Half():
    return ConstantTracker(0.5, "half")


def crossing_sequence(path, frames=60, truth=True):
    """A 2 x 3-cell car crossing the grid at 1.6 m/s behind a 3-column occluder; static sensor."""
    with SequenceWriter(path, G, frame_rate_hz=8.0, has_truth=truth, has_objects=truth, provenance={"made_by": "test"}) as w:
        for t in range(frames):
            c = 1 + t % 18
            tr = np.zeros(G.shape, np.uint8)
            tr[9:11, c : c + 3] = 1
            vis = np.ones(G.shape, np.uint8)
            vis[:, 12:15] = 0
            obj = np.zeros(1, OBJECT_DTYPE)
            obj["x"], obj["y"] = (c + 1 - G.sensor_col) * 0.2, (9.5 - G.sensor_row) * 0.2
            obj["length"], obj["width"], obj["cls"] = 0.6, 0.4, 0
            w.append(np.stack([vis, tr & vis]), t / 8.0, pose=(0.0, 0.0, 0.0),
                     truth=tr if truth else None, objects=obj if truth else None)
    return Sequence(path)


def test_report_contains_every_tracker_figure_and_table(tmp_path):
    seq = crossing_sequence(tmp_path / "s.tcseq")
    res, ex = evaluate(seq, {"last-frame": Last(), "half": Half()}, EvaluationConfig(bootstrap=50, examples=2), progress=False)
    res["odometry"] = {
        "label": "kiss-icp",
        "estimated": [[0, 0], [1, 0.1], [2, 0.1]],
        "reference": [[0, 0], [1, 0], [2, 0]],
        "errors": {"ate_rmse_m": 0.08},
    }
    path = save_results(tmp_path / "res.json", res, ex)
    out = write_report([path], tmp_path / "rep")
    page = out["html"].read_text()
    md = out["markdown"].read_text()
    for name in ("last-frame", "half"):
        assert name in page and name in md
    # Figures promised: F1 moving objects (the headline, first: the sequence has objects with velocities), F1
    # dynamic, F1 all visible, AP, F1 truth, F1 occluded, class recall, hidden-object recall, recall by speed,
    # reliability, odometry, 2 strips and the GIF = 14, each embedded as base64.
    imgs = re.findall(r"<img alt='([^']*)' src='data:image/(png|gif);base64,([A-Za-z0-9+/=]+)'>", page)
    assert len(imgs) == 14, [i[0] for i in imgs]
    assert imgs[0][0] == "F1 against horizon: moving objects (the headline)"
    assert imgs[1][0] == "F1 against horizon: dynamic cells"
    assert sum(1 for i in imgs if i[1] == "gif") == 1
    alts = {i[0] for i in imgs}
    assert {"F1 against horizon: all visible cells", "F1 truth", "F1 occluded", "reliability", "odometry",
            "Tracking through occlusion, per object class", "Objects hidden entirely, per object class",
            "recall by speed"} <= alts
    assert "What moves, by speed" in md and "| 0-0.2 m/s (n=" in md
    assert page.count("<table>") >= 6
    assert "ate_rmse_m" in page
    # Markdown references existing figure files, the HTML does not need them.
    refs = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert len(refs) == 14 and all((tmp_path / "rep" / r).is_file() for r in refs)
    assert "## s\n" in md  # the section is named after the sequence (s.tcseq), not the output folder
    # The F1 table row of last-frame holds the numbers of the results.
    f1 = res["trackers"]["last-frame"]["metrics"]["visible"]["f1_mean"]
    assert f"{f1[10]:.3f}" in md
    f1 = res["trackers"]["last-frame"]["metrics"]["dynamic"]["f1_mean"]
    assert f"{f1[10]:.3f}" in md


@pytest.mark.parametrize("corrupt, message", [
    (lambda d: d["trackers"]["half"]["metrics"]["visible"]["f1_mean"].__setitem__(3, 5.0), r"visible.f1_mean\[3\] = 5.0 lies outside \[0, 1\]"),
    (lambda d: d["trackers"]["half"].pop("metrics"), "has no metrics"),
    (lambda d: d["trackers"]["half"]["metrics"]["dynamic"]["recall_mean"].pop(), "should hold 20 values"),
    (lambda d: d["trackers"]["half"]["metrics"]["visible"].pop("f1_mean"), "visible.f1_mean is missing"),
])
def test_report_refuses_a_corrupt_results_file(tmp_path, corrupt, message):
    seq = crossing_sequence(tmp_path / "s.tcseq", truth=False)
    res, ex = evaluate(seq, {"half": Half()}, EvaluationConfig(bootstrap=0, examples=0), progress=False)
    path = save_results(tmp_path / "r.json", res)
    doc = json.loads(path.read_text())
    corrupt(doc)
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=message):
        write_report([path], tmp_path / "rep")
    assert not (tmp_path / "rep" / "report.md").exists()
    r = CliRunner().invoke(app, ["report", str(path), "--out", str(tmp_path / "rep")])
    assert r.exit_code == 2 and "corrupt" in r.output or "missing" in r.output or "should hold" in r.output


def test_report_provenance_lists_only_options_of_the_sensor(tmp_path):
    from trackcmp.report import _provenance_text

    prov = {"made_by": "trackcmp grids", "source": {"kind": "scan", "topic": "right_scan"},
            "options": {"resolution_m": 0.2, "sensor_height_m": 1.73, "n_bins": 1440, "cloud_max_range_m": 50.0, "extent_m": None}}
    text = _provenance_text(prov, two_d=True)
    assert "resolution_m=0.2" in text and "topic=right_scan" in text
    assert "sensor_height_m" not in text and "n_bins" not in text and "cloud_max_range_m" not in text and "extent_m" not in text
    assert "sensor_height_m=1.73" in _provenance_text(prov, two_d=False)


def test_strips_crop_to_the_visible_region():
    from trackcmp.plots import visible_region

    grids = np.zeros((3, 2, 21, 21), np.uint8)
    grids[0, 0, 5:8, 10:15] = 1
    grids[2, 0, 9, 3] = 1
    rs, cs = visible_region(grids, margin=1)
    assert (rs.start, rs.stop, cs.start, cs.stop) == (4, 11, 2, 16)


def test_strips_zoom_on_what_moves_at_a_readable_size(tmp_path):
    from trackcmp import plots

    grids = np.zeros((4, 2, 101, 101), np.uint8)
    grids[:, 0] = 1  # all seen
    labels = np.full((4, 101, 101), -1, np.int16)
    labels[:, 80:84, 10:14] = 0  # a standing car: the same cells in every frame
    for t in range(4):
        labels[t, 50:52, 40 + 2 * t: 42 + 2 * t] = 1  # a walker moving along a row
    rs, cs = plots.moving_region(grids, labels=labels, margin=2, min_cells=20)
    assert rs.start <= 50 and rs.stop >= 52 and cs.start <= 40 and cs.stop >= 48  # the walker's cells
    assert rs.stop - rs.start == 20 and cs.stop - cs.start == 20 and rs.stop < 80  # zoomed, not out to the car
    assert plots.moving_region(grids) == plots.visible_region(grids)  # nothing moves: the visible region
    seq = crossing_sequence(tmp_path / "s.tcseq")
    res, ex = evaluate(seq, {"last-frame": Last(), "half": Half()}, EvaluationConfig(bootstrap=0, examples=1), progress=False)
    path = save_results(tmp_path / "res.json", res, ex)
    from trackcmp.evaluation.results import load_examples, load_results

    doc = load_results(path)
    fig = plots.strip(doc, load_examples(doc), 0, 0.5)
    ax = fig.axes[0]
    box = ax.get_window_extent()
    assert max(box.width, box.height) >= 300  # pixels: a person is more than a few pixels
    assert {t.get_text() for t in fig.legends[0].get_texts()} >= {"true positive", "false positive", "false negative"}


def test_report_notes_and_no_truth(tmp_path):
    seq = crossing_sequence(tmp_path / "s.tcseq", truth=False)
    res, ex = evaluate(seq, {"half": Half()}, EvaluationConfig(bootstrap=0, examples=1), progress=False,
                       notes=["no learned trackers: no trained checkpoint is shipped"])
    path = save_results(tmp_path / "r.json", res, ex)
    page = write_report([path], tmp_path / "rep", gif=False)["html"].read_text()
    assert "no trained checkpoint is shipped" in page
    assert "F1 truth" not in page and "self-supervised scores only" in page
    assert "image/gif" not in page


def test_report_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.json: no such results file"):
        write_report([tmp_path / "missing.json"], tmp_path / "rep")
    (tmp_path / "old.json").write_text(json.dumps({"schema": "trackcmp-results", "schema_version": 0, "trackers": {"a": {}}}))
    with pytest.raises(ValueError, match="schema version 0"):
        write_report([tmp_path / "old.json"], tmp_path / "rep")
    assert not (tmp_path / "rep" / "report.html").exists()


def test_cli_evaluate_then_report(tmp_path):
    crossing_sequence(tmp_path / "s.tcseq")
    runner = CliRunner()
    r = runner.invoke(app, ["evaluate", str(tmp_path / "s.tcseq"), "-t", "trackcmp.tracker:Tracker", "--out", str(tmp_path / "r.json")])
    assert r.exit_code == 2 and "error" in r.output  # a Protocol is not a tracker
    if importlib.util.find_spec("baselines") is None:
        pytest.skip("baselines package absent")
    r = runner.invoke(app, ["evaluate", str(tmp_path / "s.tcseq"), "-t", "persistence", "-t", "static", "--out", str(tmp_path / "r.json"),
                            "--bootstrap", "20", "--no-progress"])
    assert r.exit_code == 0, r.output
    assert "persistence" in r.output and "+10" in r.output
    doc = json.loads((tmp_path / "r.json").read_text())
    assert set(doc["trackers"]) == {"persistence", "static"}
    r = runner.invoke(app, ["report", str(tmp_path / "r.json"), "--out", str(tmp_path / "rep"), "--no-gif"])
    assert r.exit_code == 0, r.output
    embedded = (tmp_path / "rep" / "report.html").read_text()
    assert "src='data:image/png;base64," in embedded and "src='figures/" not in embedded
    # --link-figures: the same figures, linked by their path in the report's folder, not embedded
    r = runner.invoke(app, ["report", str(tmp_path / "r.json"), "--out", str(tmp_path / "lean"), "--no-gif", "--link-figures"])
    assert r.exit_code == 0, r.output
    lean = (tmp_path / "lean" / "report.html").read_text()
    links = re.findall(r"<img alt='[^']*' src='([^']+)'>", lean)
    assert links and len(links) == embedded.count("<img ") and "base64" not in lean
    assert all(s.startswith("figures/") and (tmp_path / "lean" / s).is_file() for s in links)
    assert len(lean) < len(embedded) / 5
    r = runner.invoke(app, ["evaluate", str(tmp_path / "s.tcseq"), "-t", "no-such-tracker", "--out", str(tmp_path / "x.json")])
    assert r.exit_code == 2 and "unknown tracker 'no-such-tracker'" in r.output
    r = runner.invoke(app, ["report", str(tmp_path / "nothing.json"), "--out", str(tmp_path / "rep2")])
    assert r.exit_code == 2 and "no such results file" in r.output


def test_compare_on_a_sequence_path(tmp_path):
    if importlib.util.find_spec("baselines") is None:
        pytest.skip("baselines package absent")
    crossing_sequence(tmp_path / "user.tcseq")
    r = CliRunner().invoke(app, ["compare", str(tmp_path / "user.tcseq"), "--trackers", "persistence,static",
                                 "--out", str(tmp_path / "rep"), "--bootstrap", "20", "--no-gif", "--no-progress"])
    assert r.exit_code == 0, r.output
    page = (tmp_path / "rep" / "report.html").read_text()
    assert "persistence" in page and "static" in page
    assert (tmp_path / "rep" / "results.json").is_file()


def _has_simulator() -> bool:
    from trackcmp.workflows.sources import has_command

    return has_command("simulate")


def test_compare_end_to_end_on_a_tiny_simulation(tmp_path):
    if not _has_simulator():
        pytest.skip("the simulator (`trackcmp simulate`) is not available yet")
    r = CliRunner().invoke(app, ["compare", "--frames", "48", "--trackers", "persistence,static,kalman", "--out", str(tmp_path / "rep"),
                                 "--cache", str(tmp_path / "cache"), "--bootstrap", "20", "--no-progress"])
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "rep" / "results.json").read_text())
    assert set(doc["trackers"]) == {"persistence", "static", "kalman"}
    assert doc["sequence"]["has_truth"]
    page = (tmp_path / "rep" / "report.html").read_text()
    assert all(n in page for n in ("persistence", "static", "kalman")) and "image/gif" in page
    # The simulator knows velocities: the moving-object F1 is the headline, printed first and the verdict's.
    assert doc["headline"] == "moving" and list(doc["trackers"]["kalman"]["metrics"])[0] == "moving"
    assert "verdict at +1, moving objects: " in r.output and "is first at" in r.output  # on the terminal and in the report
    assert r.output.index("F1, moving objects") < r.output.index("F1, dynamic cells")
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "**Verdict** on the moving objects" in md and "- at +10, moving objects: " in md and "vs the best reference, " in md
    # A second run reuses the cached simulation.
    r2 = CliRunner().invoke(app, ["compare", "--frames", "48", "--trackers", "persistence", "--out", str(tmp_path / "rep2"),
                                  "--cache", str(tmp_path / "cache"), "--bootstrap", "0", "--no-gif", "--no-progress"])
    assert r2.exit_code == 0 and "using cached simulation" in r2.output


def test_compare_lists_trackers():
    r = CliRunner().invoke(app, ["compare", "--list-trackers"])
    assert r.exit_code == 0 and "module:Class" in r.output
    if importlib.util.find_spec("baselines") is not None:
        assert "kalman" in r.output and "persistence" in r.output
        # the two Kalman trackers share a class: the listing tells them apart by their motion model
        lines = {ln.split()[0]: ln for ln in r.output.splitlines() if ln.startswith("kalman")}
        assert "Motion model: cv." in lines["kalman"] and "Motion model: imm." in lines["kalman-imm"]
    if importlib.util.find_spec("torch") is not None and importlib.util.find_spec("deeptracking") is not None:
        # each shipped model says what it is, the grid it fits and how it was trained, from its own metadata
        line = next(ln for ln in r.output.splitlines() if ln.startswith("worlds_gru3dilconv_48"))
        assert "gru3dilconv_48 for 101 x 101 cells of 0.2 m; trained on varied static worlds, 212,000 frames (after 160,000 of worlds_gru3dilconv_48.pt@5bbcfc4), converged" in line


def test_compare_without_simulator_or_trackers_fails_clearly(tmp_path, monkeypatch):
    import trackcmp.workflows.sources as sources

    monkeypatch.setattr(sources, "has_command", lambda name: name == "info")
    r = CliRunner().invoke(app, ["compare", "--frames", "40", "--cache", str(tmp_path / "c"), "--out", str(tmp_path / "rep")])
    assert r.exit_code == 2 and "simulator" in r.output and "not available" in r.output


def test_learned_checkpoint_through_the_cli(tmp_path):
    """A (tiny, untrained) deeptracking checkpoint evaluated through `-t deeptracking=PATH`."""
    pytest.importorskip("torch")
    if importlib.util.find_spec("deeptracking") is None:
        pytest.skip("deeptracking package absent")
    try:
        from deeptracking.checkpoint import save_checkpoint
        from deeptracking.models import build_model
    except ImportError as e:
        pytest.skip(f"deeptracking API not available: {e}")
    import hashlib

    seq = crossing_sequence(tmp_path / "s.tcseq", frames=40)
    model = build_model("rnn16", G.shape)
    data = {"meta_sha256": hashlib.sha256((seq.path / "meta.json").read_bytes()).hexdigest(), "train_frames": [0, 32]}
    ckpt = save_checkpoint(tmp_path / "tiny.pt", {"architecture": "rnn16", "stm": False, "geometry": G.to_dict(),
                                                  "model": model.state_dict(), "data": data, "step": 30,
                                                  "config": {"batch": 2, "seq_len": 10},
                                                  "init": {"path": "/elsewhere/base.pt", "frames_seen": 500},
                                                  "run": {"steps": 40, "converged": False, "reason": "not converged: still rising"}})
    r = CliRunner().invoke(app, ["evaluate", str(seq.path), "-t", f"deeptracking={ckpt}", "--out", str(tmp_path / "r.json"),
                                 "--bootstrap", "0", "--no-progress"])
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "r.json").read_text())
    (name,) = doc["trackers"]
    entry = doc["trackers"][name]
    assert entry["family"] == "learned" and entry["checkpoint"]["architecture"] == "rnn16"
    assert any("trained on this very sequence" in n for n in doc["notes"])
    # The training effort and the run's verdict travel into the results and the report.
    t = entry["training"]
    assert (t["step"], t["frames_seen"], t["run_steps"], t["init_frames_seen"], t["converged"]) == (30, 600, 40, 500, False)
    r = CliRunner().invoke(app, ["report", str(tmp_path / "r.json"), "--out", str(tmp_path / "rep")])
    assert r.exit_code == 0, r.output
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "Training of the learned trackers" in md
    assert "| 600 (after 500 of `base.pt`) | 30 of 40 | no (not converged: still rising) |" in md
    r = CliRunner().invoke(app, ["info", str(ckpt)])
    assert r.exit_code == 0, r.output
    assert "rnn16 for 21 x 21 cells of 0.2 m" in r.output and "600 frames (after 500 of base.pt), not converged" in r.output
    assert "step 30 of a run of 40 steps; not converged: still rising" in r.output
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint at all")
    r = CliRunner().invoke(app, ["info", str(tmp_path / "junk.pt")])
    assert r.exit_code == 2 and "not a readable checkpoint" in r.output
    # A checkpoint for another grid is refused with a message naming both grids.
    other = GridGeometry.centred(2.0, 0.2)
    bad = save_checkpoint(tmp_path / "other.pt", {"architecture": "rnn16", "stm": False, "geometry": other.to_dict(),
                                                  "model": build_model("rnn16", other.shape).state_dict()})
    r = CliRunner().invoke(app, ["evaluate", str(seq.path), "-t", f"deeptracking={bad}", "--out", str(tmp_path / "x.json")])
    assert r.exit_code == 2 and "cannot run on this sequence's grid" in r.output


def test_compare_default_out_replaces_its_own_report_and_nothing_else(tmp_path, monkeypatch):
    """The main job, re-run without --out, regenerates reports/<name>/; a folder whose report.md is not
    one trackcmp generated is refused, and an explicit --out still needs --overwrite."""
    if importlib.util.find_spec("baselines") is None:
        pytest.skip("baselines package absent")
    crossing_sequence(tmp_path / "user.tcseq")
    monkeypatch.chdir(tmp_path)
    args = ["compare", str(tmp_path / "user.tcseq"), "--trackers", "persistence", "--bootstrap", "0", "--no-gif", "--no-progress"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    first = (tmp_path / "reports" / "user" / "results.json").stat().st_mtime_ns
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    assert (tmp_path / "reports" / "user" / "results.json").stat().st_mtime_ns != first
    r = CliRunner().invoke(app, args + ["--out", str(tmp_path / "reports" / "user")])
    assert r.exit_code == 2 and "--overwrite" in r.output
    (tmp_path / "reports" / "user" / "report.md").write_text("my own notes\n")
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 2 and (tmp_path / "reports" / "user" / "report.md").read_text() == "my own notes\n"


def test_one_sequence_evaluated_twice_gets_two_sections_named_by_their_results(tmp_path):
    seq = crossing_sequence(tmp_path / "s.tcseq", frames=40)
    paths = []
    for run in ("true-egomotion", "kiss-icp-egomotion"):
        res, ex = evaluate(seq, {"last-frame": Last()}, EvaluationConfig(bootstrap=20, examples=1), progress=False)
        paths.append(save_results(tmp_path / f"{run}.json", res, ex))
    md = write_report(paths, tmp_path / "rep", gif=False)["markdown"].read_text()
    heads = [line for line in md.splitlines() if line.startswith("## ")]
    assert heads == ["## Overview", "## s (true-egomotion)", "## s (kiss-icp-egomotion)"], heads


def _first_table(md: str) -> list[list[str]]:
    """The cells of the first Markdown table of a report, header first."""
    lines = md.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| "))
    rows = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        if not line.startswith("|---"):
            rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def test_the_first_table_holds_the_verdict_figures_and_provenance_comes_last(tmp_path):
    """The first screen answers who leads: the first table is the headline F1 of results.json at +1, a
    middle and the last blanked frame, the leader marked; where each fails follows; provenance and notes
    are folded away at the end."""
    from trackcmp.glance import glance_target

    seq = crossing_sequence(tmp_path / "s.tcseq")
    res, ex = evaluate(seq, {"last-frame": Last(), "half": Half()}, EvaluationConfig(bootstrap=50, examples=0), progress=False,
                       notes=["tracker x was left out: ValueError"])
    path = save_results(tmp_path / "res.json", res, ex)
    out = write_report([path], tmp_path / "rep", gif=False)
    md = out["markdown"].read_text()
    assert "overflow-x:auto" in out["html"].read_text()  # a wide table (the pairwise one of many trackers) scrolls inside the page
    doc = json.loads(path.read_text())
    target = glance_target(doc)  # the headline, or (no moving cell scored in so short a test) the dynamic cells
    table = _first_table(md)
    assert table[0] == ["tracker", "family", "F1 +1", "F1 +5", "F1 +10"]
    h = doc["trackers"]["half"]["metrics"]["visible"]["horizon"]
    cols = [h.index(1), h.index(5), h.index(10)]
    for row in table[1:]:
        m = doc["trackers"][row[0]]["metrics"][target]
        for cell, i in zip(row[2:], cols):
            assert cell.strip("*").startswith(f"{m['f1_mean'][i]:.3f} [{m['f1_ci_low'][i]:.2f}–{m['f1_ci_high'][i]:.2f}]")
    lead = max(doc["trackers"], key=lambda n: doc["trackers"][n]["metrics"][target]["f1_mean"][cols[-1]])
    assert "★" in dict((r[0], r[-1]) for r in table[1:])[lead]
    assert "**Where each fails:**" in md and "- **last-frame** " in md
    assert md.index("Where each fails") < md.index("![") < md.index("<details><summary>Provenance") < md.index("left out: ValueError")
    assert md.splitlines()[1].startswith("<!-- Generated by trackcmp")  # still replaceable as its own report


def test_a_multi_file_report_leads_with_the_summary_per_file_and_pooled(tmp_path):
    seq = crossing_sequence(tmp_path / "s.tcseq", frames=40)
    paths = []
    for run in ("a", "b"):
        res, ex = evaluate(seq, {"last-frame": Last(), "half": Half()}, EvaluationConfig(bootstrap=0, examples=0), progress=False)
        paths.append(save_results(tmp_path / f"{run}.json", res, ex))
    md = write_report(paths, tmp_path / "rep", gif=False)["markdown"].read_text()
    table = _first_table(md)
    assert table[0][:4] == ["results", "target", "tracker", "family"]
    pooled = {r[2]: r for r in table[1:] if r[0] == "pooled"}
    assert set(pooled) == {"last-frame", "half"}
    per_file = {(r[0], r[2]): r for r in table[1:] if r[0] != "pooled"}
    a, b = per_file[("s (a)", "last-frame")][4], per_file[("s (b)", "last-frame")][4]
    assert pooled["last-frame"][4].strip("*★ ") == f"{(float(a.strip('*').split()[0]) + float(b.strip('*').split()[0])) / 2:.3f}"


def test_a_tracker_keeps_its_colour_and_marker_in_reports_of_other_trackers(tmp_path):
    """The colour of a tracker is its own, not its place in the report: 'half' and 'last-frame' look the
    same in a report where another tracker comes first."""
    from trackcmp import plots

    seq = crossing_sequence(tmp_path / "s.tcseq", frames=40)
    styles = []
    for trackers in ({"last-frame": Last(), "half": Half()}, {"zero": ConstantTracker(0.0, "zero"), "half": Half(), "last-frame": Last()}):
        res, _ = evaluate(seq, trackers, EvaluationConfig(bootstrap=0, examples=0), progress=False)
        fig = plots.f1_vs_horizon(res, "dynamic")
        ax = fig.axes[0]
        styles.append({ln.get_label(): (ln.get_color(), ln.get_marker()) for ln in ax.get_lines() if not ln.get_label().startswith("_")})
        legend = ax.get_legend()
        assert legend.get_bbox_to_anchor().x0 >= ax.get_window_extent().x1 - 1  # outside the axes, right of them
        lo, hi = ax.get_ylim()
        assert lo < 0  # a line at 0 (the 'zero' tracker) shows above the axis
    assert styles[0]["half"] == styles[1]["half"] and styles[0]["last-frame"] == styles[1]["last-frame"]
    assert plots.tracker_style("kalman")[0] != plots.tracker_style("static")[0]


def test_a_long_title_stays_on_the_figure_beside_a_legend_of_long_names(tmp_path):
    """With the legend outside and long tracker names, the axes are narrow: the moving-object title, one
    line, ran off the figure's left edge (the driving report); wrapped, it stays on it."""
    from trackcmp import plots

    seq = crossing_sequence(tmp_path / "s.tcseq", frames=40)
    name = "drives_baselinedt_gru3dilconv_48_a_long_name"
    res, _ = evaluate(seq, {name: Half(), "last-frame": Last()}, EvaluationConfig(bootstrap=0, examples=0), progress=False)
    for target in ("moving", "dynamic"):
        fig = plots.f1_vs_horizon(res, target)
        fig.canvas.draw()
        box = fig.axes[0].title.get_window_extent(fig.canvas.get_renderer())
        assert box.x0 >= 0 and box.x1 <= fig.bbox.x1, (target, box)


def test_no_empty_category_is_drawn_or_tabled(tmp_path):
    from trackcmp import plots

    seq = crossing_sequence(tmp_path / "s.tcseq")
    res, ex = evaluate(seq, {"last-frame": Last(), "half": Half()}, EvaluationConfig(bootstrap=0, examples=0), progress=False)
    key = "occlusion_recall_by_class"
    for t in res["trackers"].values():  # a class the data has none of, as KITTI's "bus" on a drive without one
        t[key]["bus"] = {**next(iter(t[key].values())), "occluded_cells_blanked": 0, "recall_blanked": None}
    classes = res["trackers"]["half"][key]
    real = [c for c in classes if classes[c]["occluded_cells_blanked"] > 0]
    assert real == ["car"] and {"bus", "static"} <= set(classes)  # the sequence has cars only: the rest are n=0
    assert plots.shown_categories(res, key) == real
    fig = plots.class_recall(res, key)
    ticks = [t.get_text() for t in fig.axes[0].get_xticklabels()]
    assert len(ticks) == len(real) and not any("bus" in t for t in ticks)
    # a class with cells but no recall above 0 for anyone gets no empty bar group: the axis names it
    for t in res["trackers"].values():
        t[key]["truck"] = {**t[key]["car"], "recall_blanked": 0.0}
    assert plots.shown_categories(res, key) == ["car", "truck"] and plots.shown_categories(res, key, bars=True) == ["car"]
    ax = plots.class_recall(res, key).axes[0]
    assert len(ax.get_xticklabels()) == 1 and "truck" in ax.get_xlabel()
    for t in res["trackers"].values():
        del t[key]["truck"]
    path = save_results(tmp_path / "res.json", res, ex)
    md = write_report([path], tmp_path / "rep", gif=False)["markdown"].read_text()
    assert "Tracking through occlusion, per object class" in md and "(n=0)" not in md
