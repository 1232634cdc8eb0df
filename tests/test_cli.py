"""The `jaximpact` command line: `paper` and `solve` (fit and sweep have their own test files)."""

import json
import subprocess
import sys

import pytest

from jaximpact._cli import main


def test_the_parsers_rule_names_are_the_rules():
    """The parser keeps its own copy of the rule names (the rules import JAX); it is theirs."""
    from jaximpact._cli import RULE_NAMES
    from jaximpact._restitution import RULE_KINDS, RULES

    assert RULE_NAMES == tuple(RULES) == tuple(RULE_KINDS)
    assert [RULES[n].name for n in RULE_NAMES] == list(RULE_NAMES)
    assert list(RULE_KINDS.values()) == [0, 1, 2, 3]  # stored codes: never renumbered


def test_paper_prints_the_worked_results(capsys):
    assert main(["paper"]) == 0
    out = capsys.readouterr().out
    assert "0.771429" in out and "+0.051429" in out and "1.454545" in out
    assert "1.4308" in out


def test_closed_pipe_is_no_error(monkeypatch, capsys):
    # `jaximpact paper | head -1`: the reader goes away. BrokenPipeError is an OSError, which the CLI
    # otherwise reports as an error with exit code 2 (pyright found the handler unreachable).
    class ClosedPipe:
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            pass

    monkeypatch.setattr(sys, "stdout", ClosedPipe())
    assert main(["paper"]) == 0
    assert capsys.readouterr().err == ""


def test_solve_from_arguments(capsys):
    rc = main(
        [
            "solve",
            "--C",
            "4,-3;-3,4",
            "--v-minus",
            "0.6,-1",
            "--mu",
            "1",
            "--rule",
            "newton",
            "--coef",
            "0.8",
        ]
    )
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert abs(res["p_end"] - 27 / 35) < 1e-12
    assert abs(res["energy_change"] - 9 / 175) < 1e-12
    assert res["status"] == "successful" and res["stuck"] is True


def test_solve_from_json_file(tmp_path, capsys):
    spec = {"C": [[4, -3], [-3, 4]], "v_minus": [0.6, -1], "mu": 1, "rule": "poisson", "coef": 0.5}
    f = tmp_path / "impact.json"
    f.write_text(json.dumps(spec))
    assert main(["solve", "--file", str(f)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert abs(res["coefficients"]["poisson"] - 0.5) < 1e-12


@pytest.mark.parametrize(
    "argv,phrase",
    [
        (
            [
                "solve",
                "--C",
                "4,-3;-3,4",
                "--v-minus",
                "0.6,-1",
                "--mu",
                "-1",
                "--rule",
                "newton",
                "--coef",
                "0.8",
            ],
            "mu is negative",
        ),
        (
            [
                "solve",
                "--C",
                "4,x;-3,4",
                "--v-minus",
                "0.6,-1",
                "--mu",
                "1",
                "--rule",
                "newton",
                "--coef",
                "0.8",
            ],
            "--C",
        ),
        (
            [
                "solve",
                "--C",
                "1,2;2,1",
                "--v-minus",
                "0.6,-1",
                "--mu",
                "1",
                "--rule",
                "newton",
                "--coef",
                "0.8",
            ],
            "positive definite",
        ),
        (
            [
                "solve",
                "--C",
                "4,-3;-3,4",
                "--v-minus",
                "0.6,-1",
                "--mu",
                "1",
                "--rule",
                "newton",
                "--coef",
                "1.8",
            ],
            "coefficient is out of range",
        ),
        (["solve", "--file", "/nonexistent.json"], "no such file"),
        (["solve", "--C", "4,-3;-3,4"], "required"),
    ],
)
def test_bad_arguments_one_line_error(argv, phrase, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert phrase in err and "\n" not in err and "Traceback" not in err


@pytest.mark.integration
def test_console_script_runs():
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "jaximpact._cli",
            "solve",
            "--C",
            "1,2;2,1",
            "--v-minus",
            "0,-1",
            "--mu",
            "0.1",
            "--rule",
            "ivanov",
            "--coef",
            "0.5",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr and "positive definite" in r.stderr
