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
    assert "argument -n: expected an integer in [1, 1000000], got 0" in err and err.count("\n") == 1
    for bad in ("-5", "2147483648", "1e9", "nan"):  # a traceback (negative, too large), or accepted before
        assert main(["check", "--robot", "kaa", "-n", bad]) == 2
        assert capsys.readouterr().err.count("\n") == 1
    for seed in ("-1", "4294967296"):  # seeds are used as given, never cut to 32 bits
        assert main(["check", "--robot", "kaa", "-n", "3", "--seed", seed]) == 2
        assert "argument --seed: expected an integer in [0, 4294967295]" in capsys.readouterr().err
    assert main(["check", "--robot", "kaa", "--tip-link", "x", "-n", "3"]) == 2
    err = capsys.readouterr().err
    assert "tip link 'x'" in err and "unknown robot" not in err and "link6" in err
    assert main(["check", "--robot", "no_such_robot", "-n", "5"]) == 2
    err = capsys.readouterr().err
    assert "unknown robot 'no_such_robot'" in err and "kaa" in err and err.count("\n") == 1
