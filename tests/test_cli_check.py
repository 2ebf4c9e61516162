"""``jaxsoft check``: the success path on a shipped robot, and a user's bad input."""

from __future__ import annotations

from jaxsoft.cli.main import main


def test_check_a_shipped_robot_passes(capsys):
    assert main(["check", "--robot", "kaa", "-n", "20", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert "kaa" in out and "FK max |err|" in out and "OK: all within 1e-5" in out


def test_check_bad_input_is_one_line(capsys):
    assert main(["check", "--robot", "kaa", "-n", "0"]) == 2
    err = capsys.readouterr().err
    assert "must be >= 1" in err and err.count("\n") == 1
    assert main(["check", "--robot", "no_such_robot", "-n", "5"]) == 2
    err = capsys.readouterr().err
    assert "unknown robot 'no_such_robot'" in err and "kaa" in err and err.count("\n") == 1
