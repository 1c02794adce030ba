"""CLI habits (issue 16): "did you mean" in identify (columns, --kind), serve-sim (--plant)
and for any misspelled choice or subcommand; robot runs' progress is off when not a TTY."""

from __future__ import annotations

import pytest

from jointlab.cli import main
from jointlab.log import Log


def _csv(tmp_path):
    import numpy as np

    t = np.arange(400) * 1e-3
    cols = {"t": t, "thetta": np.sin(t), "theta_dot": np.cos(t), "tau": t, "u": t}
    return Log(cols, {"valve_ratio": 1.0}).to_csv(tmp_path / "x.csv")


@pytest.mark.parametrize("args,needle", [
    (["identify", "{csv}", "--kind", "modle"], "did you mean 'model'?"),
    (["identify", "{csv}"], "missing column(s) theta (did you mean 'thetta'?)"),
    (["serve-sim", "--plant", "hydraulic_papr"], "did you mean 'hydraulic-paper'?"),
    (["indentify", "x.csv"], "did you mean 'identify'?"),
    (["log", "exprot"], "did you mean 'export'?"),
])
def test_did_you_mean(tmp_path, capsys, args, needle):
    csv = str(_csv(tmp_path))
    assert main([a.replace("{csv}", csv) for a in args]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1


def test_quiet_is_a_robot_flag(capsys):
    assert main(["run", "hyd-step", "--quiet"]) == 2
    assert "--robot" in capsys.readouterr().err


def test_no_progress_lines_when_stderr_is_not_a_terminal(tmp_path, capsys):
    assert main(["run", "hyd-step", "--robot", "inproc://", "--duration", "0.03",
                 "--out", str(tmp_path)]) == 0
    assert "%)" not in capsys.readouterr().err


def test_the_seed_range_prints_as_an_integer(capsys):
    from jointlab.sweep import MAX_SEED

    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    assert f"[0, {MAX_SEED}]" in " ".join(capsys.readouterr().out.split())
    assert main(["sweep", "hyd-step", "--seed", "-1", "--out", "x"]) == 2
    assert f"allowed [0, {MAX_SEED}]" in capsys.readouterr().err
