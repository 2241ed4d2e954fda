"""`gcs synth`: the gain-bound options, and no traceback when the reader of stdout goes away."""

import json
import subprocess
import sys

from gcs import cli


def test_wider_interval_needs_a_wider_disk(capsys) -> None:  # type: ignore[no-untyped-def]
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


def test_bad_gain_bound_is_a_usage_error(capsys) -> None:  # type: ignore[no-untyped-def]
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
