"""Bad command lines, table-driven: a number outside what its option can be, an output path that cannot be
written, a missing optional extra. Each exits 2 naming the option, the value and the accepted range, before
any work starts (the table's commands would otherwise pretrain, train or stream for minutes)."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from diagrams.cli import main

NUMBERS = [  # (argv, what stderr names)
    (
        ["oracle", "--task", "psm-reach", "--seed", "-1"],
        "argument --seed: expected an integer in [0, 2147483647], got -1",
    ),
    (
        ["oracle", "--task", "psm-reach", "--port", "99999"],
        "argument --port: expected an integer in [0, 65535], got 99999",
    ),
    (["oracle", "--task", "psm-reach", "--episodes", "0"], "argument --episodes: expected an integer in [1, 1000000]"),
    (["adapt", "--task", "psm-reach", "--seed", "-5"], "argument --seed: expected an integer in [0, 2147483647]"),
    (["pretrain", "--task", "psm-reach", "--out", "x.pt", "--steps", "0"], "argument --steps: expected an integer"),
    (["pretrain", "--task", "psm-reach", "--out", "x.pt", "--batch-size", "-1"], "argument --batch-size"),
    (["pretrain", "--task", "psm-reach", "--out", "x.pt", "--threads", "100000"], "argument --threads"),
    (["compare", "--seeds", "0"], "argument --seeds: expected an integer in [1, 1000], got 0"),
    (["adl", "--seed", "-1", "list"], "argument --seed: expected an integer in [0, 2147483647]"),
    (["fake-dvrk", "--client", "127.0.0.1:1", "--port", "99999"], "argument --port: expected an integer in [0, 65535]"),
    (["fake-dvrk", "--client", "127.0.0.1:99999"], "port: expected an integer in [1, 65535], got 99999"),
    (["evaluate", "--policy", "p.zip", "--task", "psm-reach", "--episodes", "-3"], "argument --episodes"),
    (["real", "psm-reach-grasp", "--config", "lab.yaml", "--seed", "-1"], "argument --seed"),
    (["demo", "--seed", "99999999999"], "argument --seed: expected an integer in [0, 2147483647], got 99999999999"),
    (["bench", "hardware", "--receive-cost", "PSM1", "--rates", "-5"], "--rates: expected rates in (0, 10000] Hz"),
    (["bench", "hardware", "--receive-cost", "FOO"], "arm must start with PSM or ECM (e.g. PSM1, ECM), got 'FOO'"),
    (["bench", "hardware", "--rates", "-5"], "rate must be > 0 Hz, got -5.0"),
    (
        ["bench", "envs", "--tasks", "psm-reach-around", "--task-config", "/nonexistent/c.yaml"],
        "config /nonexistent/c.yaml: cannot read it",
    ),
]


@pytest.mark.parametrize("argv, message", NUMBERS, ids=[" ".join(a) for a, _ in NUMBERS])
def test_a_number_outside_its_options_range_exits_2_naming_it(capsys, argv, message):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def _file(tmp_path):
    (tmp_path / "a-file").write_text("")
    return tmp_path / "a-file"


OUTPUTS = [  # (argv given the folder of an existing file, what stderr names)
    (lambda f: ["pretrain", "--task", "psm-reach", "--out", f"{f}/x.pt"], "is a file, so no folder can be made"),
    (lambda f: ["compare", "--out", str(f)], "is a file; expected a folder"),
    (lambda f: ["ablate", "all", "--out", str(f)], "is a file; expected a folder"),
    (lambda f: ["demo", "--out", str(f)], "is a file; expected a folder"),
    (lambda f: ["adl", "plot", "spoon-pick", "--out", f"{f}/a.png"], "is a file, so no folder can be made"),
    (lambda f: ["adl", "plot", "spoon-pick", "--out", str(f.parent)], "is a folder; expected a file path"),
    (lambda f: ["adl", "plot", "spoon-pick", "--out", "/dev/null"], "cannot be overwritten"),
    (lambda f: ["oracle", "--task", "psm-reach", "--record", f"{f}/o.html"], "--record"),
    (lambda f: ["adapt", "--task", "psm-reach", "--trace", f"{f}/t.jsonl"], "--trace"),
    (lambda f: ["view", "--record", f"{f}/v.html"], "--record"),
    (lambda f: ["fake-dvrk", "--client", "127.0.0.1:1", "--stats", f"{f}/s.json"], "--stats"),
    (lambda f: ["real", "psm-reach-grasp", "--config", "lab.yaml", "--out", str(f)], "is a file; expected a folder"),
]


@pytest.mark.parametrize("index", range(len(OUTPUTS)), ids=[str(i) for i in range(len(OUTPUTS))])
def test_an_output_path_that_cannot_be_written_exits_2_before_any_work(tmp_path, capsys, index):
    make, message = OUTPUTS[index]
    started = time.monotonic()
    assert main(make(_file(tmp_path))) == 2
    assert message in capsys.readouterr().err
    assert time.monotonic() - started < 30, "refused before the work, not after it"


def test_a_missing_optional_extra_exits_2_naming_the_extra(tmp_path):
    # stable-baselines3 hidden from the import system of a fresh interpreter
    code = (
        "import sys; sys.modules['stable_baselines3'] = None; from diagrams.cli import main; "
        f"sys.exit(main(['evaluate', '--policy', {str(tmp_path / 'p.zip')!r}, '--task', 'psm-reach']))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert "the optional extra 'sb3'" in done.stderr + done.stdout and "Traceback" not in done.stderr
