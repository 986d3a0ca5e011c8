"""Issue 44: a bad option value is one line ``trackcmp: error: ...`` that names the option the user
typed (``--shown``), not the config field behind it (``shown``), with exit status 2.

The typed configs raise :class:`trackcmp.errors.BadField` (naming the field, for library users);
each command names its options through its table in :mod:`trackcmp.optionnames`.  Every case fails
at validation, before any work (no training, tracking or simulation is run).
"""

from __future__ import annotations

import pickle

import pytest
import typer

from test_data_safety import error_line, run, tiny_sequence

from trackcmp.cli import app
from trackcmp.errors import BadField
from trackcmp.optionnames import OPTIONS

SEQ = "SEQ"  # replaced by a tiny sequence

CASES = [
    # train: TrainConfig (its options are the fields, dashed, but for --time-budget and --compile)
    (["train", "nosuch.tcseq", "--shown", 0, "--hidden", 10], "--shown and --hidden must be at least 1 frame; got 0 / 10"),
    (["train", "nosuch.tcseq", "--shown", 3], "--shown and --hidden go together"),
    (["train", "nosuch.tcseq", "--lr", -1], "--lr must be a positive number; got -1.0"),
    (["train", "nosuch.tcseq", "--grad-clip", -1], "--grad-clip must be >= 0; got -1.0"),
    (["train", "nosuch.tcseq", "--seq-len", 0], "--seq-len must be at least 1; got 0"),
    (["train", "nosuch.tcseq", "--f1-cells", "nosuch"], "--f1-cells must be visible or dynamic; got 'nosuch'"),
    (["train", "nosuch.tcseq", "--predictable-mask", "x"], "--predictable-mask must be auto, on or off"),
    (["train", "nosuch.tcseq", "--arch", "nosuch"], "--arch: unknown architecture 'nosuch'"),
    (["train", "nosuch.tcseq", "--fused", "--compile"], "--fused and --compile exclude each other"),
    (["train", "nosuch.tcseq", "--time-budget", "-5"], "--time-budget: cannot read the duration '-5'"),
    (["train", "nosuch.tcseq", "--time-budget", "0"], "--time-budget: a duration must be a positive time"),
    # compare --train: TrainConfig through compare's --train-* options
    (["compare", SEQ, "--train", "--train-lr", -1], "--train-lr must be a positive number; got -1.0"),
    (["compare", SEQ, "--train", "--train-steps", 0], "--train-steps must be at least 1; got 0"),
    (["compare", SEQ, "--train", "--train-val-every", 0], "--train-val-every must be at least 1; got 0"),
    (["compare", SEQ, "--train", "--train-f1-cells", "x"], "--train-f1-cells must be visible or dynamic"),
    (["compare", SEQ, "--train", "--train-dynamic-weight", 0], "--train-dynamic-weight must be a positive number"),
    (["compare", SEQ, "--train", "--seq-len", 0], "--seq-len must be at least 1; got 0"),
    (["compare", SEQ, "--train", "--shown", 0, "--hidden", 2], "--shown and --hidden must be at least 1 frame"),
    (["compare", SEQ, "--train", "--time-budget", "0"], "--time-budget: a duration must be a positive time"),
    # compare: EvaluationConfig
    (["compare", SEQ, "--shown", 0, "--hidden", 2], "--shown must be a positive whole number of frames; got 0"),
    (["compare", SEQ, "--max-windows", 0], "--max-windows must be a positive whole number of windows; got 0"),
    (["compare", SEQ, "--bootstrap", -1], "--bootstrap must be >= 0 resamples; got -1"),
    # evaluate: EvaluationConfig (two options differ from their fields)
    (["evaluate", SEQ, "-t", "static", "--predictable", "x"], "--predictable must be auto, on or off; got 'x'"),
    (["evaluate", SEQ, "-t", "static", "--moving-speed", 0], "--moving-speed must be a positive speed in m/s"),
    (["evaluate", SEQ, "-t", "static", "--test-fraction", 2], "--test-fraction must lie strictly between 0 and 1"),
    # grids: GridConfig and OdometryConfig (fields with units: resolution_m is --resolution)
    (["grids", SEQ, "--resolution", 0], "--resolution must be a finite positive number; got 0.0"),
    (["grids", SEQ, "--noise-xy", -1], "--noise-xy must be a non-negative sigma; got -1.0"),
    (["grids", SEQ, "--on-failure", "x"], "--on-failure must be 'stop' or 'mark'; got 'x'"),
    (["grids", SEQ, "--egomotion", "x"], "--egomotion must be one of"),
    # odometry: OdometryConfig
    (["odometry", SEQ, "--max-speed", 0], "--max-speed must be positive; got 0.0"),
    (["odometry", SEQ, "--min-range", -1], "--min-range must be a finite non-negative number; got -1.0"),
    (["odometry", SEQ, "--max-range", 1, "--min-range", 2], "--max-range and --min-range must be in order"),
    # track: the baselines' run and search settings
    (["track", SEQ, "--max-distance", -1], "--max-distance must be positive; got -1.0"),
    (["track", SEQ, "--train-fraction", 2], "--train-fraction must lie in (0, 1); got 2.0"),
    (["track", SEQ, "--tune", "--trials", 0], "--trials must be at least 1; got 0"),
    (["track", SEQ, "--tracker", "dogma", "--train-fraction", 0], "--train-fraction must lie in (0, 1); got 0.0"),
    # simulate: DetectorNoise, and the scenarios' pydantic configs
    (["simulate", "detections", SEQ, "--view", "x"], "--view must be 'camera' or 'all'; got 'x'"),
    (["simulate", "detections", SEQ, "--detect-probability", 2], "--detect-probability must lie in [0, 1]; got 2.0"),
    (["simulate", "detections", SEQ, "--position-std", -1], "--position-std must be >= 0; got -1.0"),
    (["simulate", "driving", "--speed", 100], "--speed: Input should be less than or equal to 30"),
    (["simulate", "intersection", "--range-noise", -1], "--range-noise: Input should be greater than or equal to 0"),
]

# Where each command writes (so that the case also shows nothing was written).
OUT = {"train": ["--out", "run"], "compare": ["--out", "rep", "--no-progress"], "evaluate": ["--out", "r.json"],
       "grids": ["--out", "g.tcseq"], "odometry": ["--out", "odo"], "track": [], "simulate": ["--out", "sim"]}


@pytest.mark.parametrize("args, says", CASES, ids=[" ".join(map(str, a[:4])) for a, _ in CASES])
def test_a_bad_option_is_one_line_naming_the_option(tmp_path, monkeypatch, args, says):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("TRACKCMP_CACHE", str(tmp_path / "cache"))
    seq = tiny_sequence(tmp_path / "s.tcseq") if SEQ in args else None
    before = sorted(p.name for p in tmp_path.iterdir())
    r = run(*[seq if a == SEQ else a for a in args], *OUT[args[0]])
    assert r.exit_code == 2, r.output
    line = error_line(r)
    assert [ln for ln in r.output.splitlines() if ln.strip()] == [line]  # that line only
    assert says in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # refused before anything was written


def _options(command: str) -> set[str]:
    group = typer.main.get_command(app)
    cmd = group
    for part in command.split(" --")[0].split():
        cmd = cmd.commands[part]
    return {o for p in cmd.params for o in (*p.opts, *p.secondary_opts)}


@pytest.mark.parametrize("command", sorted(OPTIONS))
def test_every_option_the_tables_name_is_an_option_of_its_command(command):
    missing = {field: flag for field, flag in OPTIONS[command].items() if flag not in _options(command)}
    assert not missing


def test_a_config_names_its_field_for_library_users():
    from deeptracking.config import TrainConfig
    from trackcmp.evaluation import EvaluationConfig

    with pytest.raises(BadField, match=r"^lr must be a positive number; got -1") as e:
        TrainConfig(lr=-1.0).validate()
    assert e.value.fields == ("lr",) and isinstance(e.value, ValueError)
    with pytest.raises(BadField, match=r"^shown and hidden must be at least 1 frame") as e:
        TrainConfig(shown=0, hidden=10).validate()
    assert e.value.say({"shown": "--shown", "hidden": "--hidden"}.get).startswith("--shown and --hidden must")
    with pytest.raises(BadField, match=r"^predictable_mask must be auto, on or off"):
        EvaluationConfig(predictable_mask="x")
    copy = pickle.loads(pickle.dumps(e.value))  # a worker process's error arrives whole
    assert (type(copy), copy.fields, str(copy)) == (BadField, e.value.fields, str(e.value))
