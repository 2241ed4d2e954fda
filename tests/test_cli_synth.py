"""`gcs synth`: the gain-bound options, and no traceback when the reader of stdout goes away."""

import json
import subprocess
import sys

import pytest

from gcs import cli


def test_wider_interval_needs_a_wider_disk(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["synth", "--lambda-lo", "0.05", "--lambda-hi", "8"]) == 1
    assert "infeasible" in capsys.readouterr().err
    rc = cli.main(["synth", "--json", "--lambda-lo", "0.05", "--lambda-hi", "8",
                   "--decay-rate", "0.03", "--max-rate", "60"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["status"] == "optimal" and doc["lambda_interval"] == [0.05, 8.0]
    assert doc["gain_bound"]["center"] - doc["gain_bound"]["radius"] == 0.03 or abs(
        doc["gain_bound"]["center"] - doc["gain_bound"]["radius"] - 0.03) < 1e-12
    assert all(p["max_real_pole"] < -0.03 for p in doc["recheck"])


def test_bad_gain_bound_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["synth", "--decay-rate", "5", "--max-rate", "1"]) == 2
    assert "--decay-rate/--max-rate" in capsys.readouterr().err


def test_closed_stdout_gives_no_traceback() -> None:
    """`gcs synth | true`: the reader is gone before gcs writes (it imports cvxpy first)."""
    proc = subprocess.run(
        f"{sys.executable} -m gcs.cli synth --json | true; echo \"rc=${{PIPESTATUS[0]}}\" >&2",
        shell=True, executable="/bin/bash", capture_output=True, text=True, timeout=120,
    )
    assert "Traceback" not in proc.stderr and "BrokenPipeError" not in proc.stderr, proc.stderr
    assert "rc=141" in proc.stderr


@pytest.mark.parametrize(
    "argv",
    [
        ["--lambda-hi", "inf"],
        ["--lambda-lo", "nan"],
        ["--lambda-hi", "1e300"],
        ["--max-rate", "inf"],
        ["--max-rate", "1e300"],
        ["--max-rate", "nan"],
        ["--decay-rate=-inf"],
        ["--decay-rate", "1e-300"],
    ],
)
def test_non_finite_or_absurd_numbers_are_one_usage_error(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    """Validated at the edge: one line naming the option and the accepted range, exit 2."""
    assert cli.main(["synth", *argv]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert argv[0].split("=")[0] in err and "Traceback" not in err


def test_observer_poles_print_as_real_numbers(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["synth"]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if "observer" in ln)
    assert "j" not in line.split("poles", 1)[1], line
    assert "[-3, -3.5, -4, -4.5]" in line, line


def test_json_numbers_carry_no_float_noise(capsys: pytest.CaptureFixture[str]) -> None:
    """`"lam": 1.1800000000000002` -> `1.18`: floats are written with 12 significant digits."""
    assert cli.main(["synth", "--json"]) == 0
    text = capsys.readouterr().out
    doc = json.loads(text)
    lams = [p["lam"] for p in doc["recheck"]]
    assert 1.18 in lams and 0.37 in lams
    assert "00000000" not in text and "99999999" not in text
