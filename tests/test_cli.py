"""The command line as a newcomer meets it: the main job first, help that can be read, one name for
one option, messages that say what is wrong and how to go on."""

from __future__ import annotations

from typer.main import get_command
from typer.testing import CliRunner

from trackcmp.cli import app


def test_compare_comes_first_and_help_is_wide_enough_to_read():
    r = CliRunner().invoke(app, ["--help"], terminal_width=80)
    assert r.exit_code == 0
    commands = [line.split()[0] for line in r.output.split("Commands:")[1].splitlines() if line.startswith("  ") and line[2:3].strip()]
    assert commands[0] == "compare", commands
    assert "..." not in r.output.split("Commands:")[1]  # no short help cut off
    r = CliRunner().invoke(app, ["compare", "--help"], terminal_width=80)
    assert r.exit_code == 0
    lines = r.output.splitlines()
    assert len(lines) < 150 and max(map(len, lines)) <= 100
    # every description line is at least 40 characters wide where it wraps (rich's panels left 22)
    desc = [ln for ln in lines if ln.startswith(" " * 20) and ln.strip()]
    assert desc and max(len(ln.strip()) for ln in desc) >= 40


def test_one_name_for_the_training_budget_and_the_old_one_hidden():
    group = get_command(app)
    compare, train = group.commands["compare"], group.commands["train"]
    assert "--time-budget" in {o for p in train.params for o in p.opts}
    by_opt = {o: p for p in compare.params for o in p.opts}
    assert "--time-budget" in by_opt and "--train-budget" in by_opt and by_opt["--train-budget"].hidden
    out = CliRunner().invoke(app, ["compare", "--help"]).output
    assert "--time-budget" in out and "--train-budget" not in out
    # the split defaults, which differ, are stated in each help
    def option_help(text: str, opt: str) -> str:
        return text.split(f"\n  {opt} ")[1].split("\n  --")[0]

    assert "0.2" in option_help(out, "--split") and "0.3" in option_help(out, "--test-fraction")
    assert "0.3" in option_help(CliRunner().invoke(app, ["evaluate", "--help"]).output, "--test-fraction")


def test_init_and_from_scratch_are_refused_together(tmp_path):
    r = CliRunner().invoke(app, ["compare", str(tmp_path / "x.log"), "--train", "--from-scratch", "--init", str(tmp_path / "m.pt")])
    assert r.exit_code == 2 and "--init and --from-scratch" in r.output


def test_mot_line_for_a_class_without_ground_truth():
    from trackcmp.workflows.track import format_mot

    m = {"num_objects": 0, "mota": float("-inf"), "motp": float("nan"), "num_false_positives": 7}
    line = format_mot(m, "Cyclist")
    assert line.startswith("no ground truth for Cyclist") and "7 boxes" in line and "-inf" not in line and "nan" not in line


def test_info_says_how_to_continue_each_kind_of_run(tmp_path):
    for where, right, wrong in ((tmp_path / "cache" / "selftrain" / "walk-gru", "compare --train command again", "--resume"),
                                (tmp_path / "runs" / "mine", "trackcmp train command and --resume", "compare")):
        where.mkdir(parents=True)
        (where / "train.lock").write_text("")
        r = CliRunner().invoke(app, ["info", str(where)])
        assert r.exit_code == 0, r.output
        assert right in r.output and wrong not in r.output, r.output


def test_the_evaluate_bar_names_what_it_counts_and_the_tracker(tmp_path, capsys):
    import sys

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from test_report import Half, Last, crossing_sequence
    from trackcmp.evaluation import EvaluationConfig, evaluate

    seq = crossing_sequence(tmp_path / "s.tcseq", frames=40)
    evaluate(seq, {"last-frame": Last(), "half": Half()}, EvaluationConfig(bootstrap=0, examples=0), progress=True)
    err = capsys.readouterr().err
    assert "evaluate 2 trackers x" in err and "windows" in err and "half" in err


def _readme_commands(text: str) -> list[list[str]]:
    """The trackcmp command lines of the README's code blocks, as argument lists (comments cut off)."""
    import re
    import shlex

    out = []
    for lang, block in re.findall(r"```(\w*)\n(.*?)```", text, re.S):
        if lang not in ("", "bash"):  # a Python example is no command line
            continue
        for line in block.splitlines():
            line = line.split("  #", 1)[0].strip()
            if line.startswith("trackcmp "):
                out.append(shlex.split(line)[1:])
    return out


def test_the_readme_is_one_screen_of_commands_that_parse():
    """The README is at most 150 lines; each trackcmp command it shows names a command and options that
    exist (its --help exits 0); its install and test lines are the ones .ci/run runs."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    text = (root / "README.md").read_text()
    assert len(text.splitlines()) <= 150
    commands = _readme_commands(text)
    assert len(commands) >= 5 and ["compare"] in commands
    group = get_command(app)
    for args in commands:
        cmd, words = group, []
        while args and not args[0].startswith("-") and hasattr(cmd, "commands") and args[0] in cmd.commands:
            cmd = cmd.commands[args[0]]
            words.append(args.pop(0))
        assert words, f"README: trackcmp {' '.join(args)}: no such command"
        known = {o for p in cmd.params for o in (*p.opts, *getattr(p, "secondary_opts", []))}
        unknown = [a.split("=")[0] for a in args if a.startswith("--") and a.split("=")[0] not in known]
        assert not unknown, f"README: trackcmp {' '.join(words)} has no option {', '.join(unknown)}"
        r = CliRunner().invoke(app, [*words, "--help"])
        assert r.exit_code == 0, (words, r.output)
    ci = (root / ".ci" / "run").read_text()
    for line in ('pip install torch==2.13.0', 'pip install -e ".[test]"', "python -m pytest"):
        assert f"\n{line}\n" in ci and f"\n{line}\n" in text, line
