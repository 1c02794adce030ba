"""Issue 12, items 8-11: every run has a bounded size; outputs are checked before any work;
no command writes over its input and every write is atomic; a user's mistake is one line and
exit 2, naming the input. Each test goes through ``jointlab.cli.main`` and refuses before
anything large runs."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from jointlab.cli import main
from jointlab.experiments import run_experiment
from jointlab.log import Log


def _err(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("jointlab: error:") and "\n" not in err and "Traceback" not in err, err
    return err


def _no_work(monkeypatch, *targets: str) -> None:
    """Make the work of a command fail the test if it starts (module.attr names)."""
    import importlib

    def ran(*a, **k):
        raise AssertionError("the command started its work before refusing")

    for t in targets:
        mod, attr = t.rsplit(".", 1)
        monkeypatch.setattr(importlib.import_module(mod), attr, ran)


@pytest.fixture(scope="module")
def log_csv(tmp_path_factory):
    d = tmp_path_factory.mktemp("hard")
    run_experiment("ident-valve", {"duration_s": 4}, out_dir=d, plots=False)
    return d / "ident-valve_valve.csv"


@pytest.fixture
def afile(tmp_path):
    p = tmp_path / "afile"
    p.write_text("x")
    return p


# -- 8: bounded size ---------------------------------------------------------------------
@pytest.mark.parametrize("value", ["1e-12", "1e-320", "1e-3"])
def test_run_size_is_capped_and_names_the_key(value, capsys, monkeypatch):
    _no_work(monkeypatch, "jointlab.simulate.simulate")
    assert main(["run", "tbvc-torque", "--set", f"omega_des_rad_s={value}"]) == 2
    err = _err(capsys)
    assert "omega_des_rad_s" in err and "limited to 2000000 steps" in err
    assert "duration=inf" not in err


def test_run_size_cap_covers_every_runner(monkeypatch):
    from jointlab.batch import run_batch
    from jointlab.errors import JointlabError
    from jointlab.experiments import build_cases

    with pytest.raises(JointlabError, match="omega_des_rad_s"):
        build_cases("tbvc-torque", {"omega_des_rad_s": 1e-9})
    _no_work(monkeypatch, "jointlab.simulate.simulate", "jointlab.fast.run_jobs")
    df = run_batch("tbvc-torque", [{"omega_des_rad_s": 1e-9}])
    assert "limited to" in df["error"][0]


def test_list_length_is_capped(capsys, monkeypatch):
    _no_work(monkeypatch, "jointlab.simulate.simulate")
    many = ",".join(["0.5"] * 33)
    assert main(["run", "tbvc-velocity", "--set", f"omega_des_rad_s={many}"]) == 2
    err = _err(capsys)
    assert "omega_des_rad_s" in err and "33 values" in err and "32" in err


@pytest.mark.parametrize("argv, words", [
    (["--grid", "k_pos=1000:2000:10000", "--grid", "k_vel=20:400:10000"], "100000000 variants"),
    (["--grid", "k_pos=1000:2000:1000000000000"], "N=1000000000000"),
    (["--perturb", "mass_scale=0.1", "--samples", "2000000"], "--samples"),
    (["--grid", "k_pos=1000:2000:1000", "--perturb", "mass_scale=0.1", "--samples", "2000"],
     "2000000 variants"),
])
def test_sweep_size_is_capped(argv, words, capsys, monkeypatch, tmp_path):
    _no_work(monkeypatch, "jointlab.sweep.backends.run_backend")
    assert main(["sweep", "hyd-step", *argv, "--out", str(tmp_path / "s"), "-q"]) == 2
    assert words in _err(capsys)


def test_interrupted_sweep_keeps_completed_chunks(capsys, monkeypatch, tmp_path):
    import jointlab.batch

    real, calls = jointlab.batch.run_batch, []

    def second_interrupts(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(jointlab.batch, "run_batch", second_interrupts)
    out = tmp_path / "sw"
    rc = main(["sweep", "hyd-step", "--grid", "k_pos=1000:2000:6", "--chunk-size", "2",
               "--workers", "1", "--no-margins", "--out", str(out), "-q"])
    err = capsys.readouterr().err
    assert rc == 130 and "2 of 6 variants done" in err and "results.partial.csv" in err
    import pandas as pd

    df = pd.read_csv(out / "results.partial.csv")
    assert list(df["variant"]) == [0, 1] and not (out / "results.csv").exists()


def test_finished_sweep_leaves_no_chunks(capsys, tmp_path):
    out = tmp_path / "sw"
    assert main(["sweep", "hyd-step", "--grid", "k_pos=1000:2000:4", "--chunk-size", "2",
                 "--workers", "1", "--no-margins", "--out", str(out), "-q"]) == 0
    assert (out / "results.csv").is_file() and not (out / "chunks").exists()
    assert not list(out.glob(".*")) and not (out / "results.partial.csv").exists()


# -- 9: outputs checked before any work --------------------------------------------------
@pytest.mark.parametrize("where", ["under_a_file", "proc"])
@pytest.mark.parametrize("cmd", ["run", "identify", "sweep", "export", "reproduce"])
def test_bad_output_is_refused_before_any_work(cmd, where, afile, log_csv, tmp_path, capsys,
                                               monkeypatch):
    bad = str(afile / "x") if where == "under_a_file" else "/proc/jointlab-out/x"
    mcap = tmp_path / "run.mcap"
    mcap.write_bytes(b"\x89MCAP0\r\n")
    argv, work = {
        "run": (["run", "hyd-step", "--out", bad], "jointlab.simulate.simulate"),
        "identify": (["identify", str(log_csv), "--out", bad], "jointlab.ident.logs.load_log"),
        "sweep": (["sweep", "hyd-step", "--grid", "k_pos=1000:2000:2", "--out", bad, "-q"],
                  "jointlab.sweep.backends.run_backend"),
        "export": (["log", "export", str(mcap), "--csv", bad + ".csv"],
                   "jointlab.log.mcap.read_mcap"),
        "reproduce": (["reproduce", "--out", bad, "-q"], "jointlab.experiments.run_experiment"),
    }[cmd]
    _no_work(monkeypatch, work)
    assert main(argv) == 2
    err = _err(capsys)
    assert ("--out" in err or "--csv" in err) and ("afile" in err or "/proc" in err)


# -- 10: never over an input; atomic writes ----------------------------------------------
def _mcap(path):
    from jointlab.log.mcap import McapLogWriter

    w = McapLogWriter(path, {"case": "up"}, flush_s=0.05)
    for k in range(50):
        t = k * 1e-3
        w.push((t, math.sin(t), math.cos(t), 10.0 + k, 1.0, 2.0 * k, 0.5, 0.0, 0.0, 1e-5, 2e-6,
                1.0, 0.0, t, 2.0 * (k - 1)))
    w.close()
    return path


def test_log_export_never_writes_over_its_input(tmp_path, capsys):
    m = _mcap(tmp_path / "run.mcap")
    before = m.read_bytes()
    assert main(["log", "export", str(m), "--csv", str(m)]) == 2
    assert "input" in _err(capsys)
    os.link(m, tmp_path / "same.csv")  # the same file under another name
    assert main(["log", "export", str(m), "--csv", str(tmp_path / "same.csv")]) == 2
    assert "input" in _err(capsys)
    assert m.read_bytes() == before
    assert main(["log", "export", str(m), "--csv", str(tmp_path / "run.csv")]) == 0
    assert len(Log.from_csv(tmp_path / "run.csv")) == 50


def test_an_interrupted_write_keeps_the_old_file(tmp_path, monkeypatch):
    p = tmp_path / "a.csv"
    Log({"t": np.arange(3.0), "x": np.ones(3)}).to_csv(p)
    before = p.read_bytes()

    def broken(f, *a, **k):
        f.write("1,")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savetxt", broken)
    with pytest.raises(KeyboardInterrupt):
        Log({"t": np.arange(5.0), "x": np.zeros(5)}).to_csv(p)
    assert p.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["a.csv", "a.meta.json"]


# -- 11: one line, exit 2, naming the input ----------------------------------------------
def _variant(log_csv, tmp_path, how: str):
    import json

    from jointlab.log import meta_path

    text = log_csv.read_bytes()
    p = tmp_path / f"{how}.csv"
    side = json.loads(meta_path(log_csv).read_text())
    if how == "nonutf8":
        p.write_bytes(text.replace(b"theta_dot", b"theta\xff_dot", 1))
    elif how == "bom":
        p.write_bytes(b"\xef\xbb\xbf" + text)
    else:  # a meta field of the wrong type (in the sidecar JSON)
        p.write_bytes(text)
        key, value = how.split("=", 1)
        side["meta"][key] = json.loads(value)
    meta_path(p).write_text(json.dumps(side))
    return p


@pytest.mark.parametrize("how, argv, words", [
    ("nonutf8", [], "not UTF-8"),
    ('valve_ratio="abc"', [], "meta valve_ratio"),
    ("valve_ratio=null", [], "meta valve_ratio"),
    ('valve_ratio=[1, 2]', [], "meta valve_ratio"),
    ('k_torque="x"', ["--kind", "kod"], "meta k_torque"),
])
def test_bad_csv_content(how, argv, words, log_csv, tmp_path, capsys):
    p = _variant(log_csv, tmp_path, how)
    assert main(["identify", str(p), *argv]) == 2
    err = _err(capsys)
    assert words in err and p.name in err


def test_csv_with_a_bom_reads(log_csv, tmp_path, capsys):
    p = _variant(log_csv, tmp_path, "bom")
    assert Log.from_csv(p).names == Log.from_csv(log_csv).names
    assert main(["identify", str(p), "--json"]) == 0


def test_unreadable_inputs(tmp_path, capsys):
    unreadable = "/proc/self/mem"  # opens, but reading at offset 0 fails (EIO), even as root
    assert main(["identify", unreadable]) == 2
    assert "cannot be read" in _err(capsys)
    assert main(["log", "export", unreadable, "--csv", str(tmp_path / "x.csv")]) == 2
    assert "cannot be read" in _err(capsys)
    for key in (unreadable, str(tmp_path)):
        assert main(["serve-sim", "--plant", "hydraulic-paper", "--key-file", key,
                     "--duration", "0.01"]) == 2
        assert "--key-file" in _err(capsys)
        assert main(["run", "hyd-step", "--robot", "udp://127.0.0.1:9", "--key-file",
                     key]) == 2
        assert "--key-file" in _err(capsys)


def test_a_folder_is_not_said_to_be_missing(tmp_path, capsys):
    assert main(["identify", str(tmp_path)]) == 2
    err = _err(capsys)
    assert "folder" in err and "does not exist" not in err


@pytest.mark.parametrize("argv, words", [
    (["--fit-fraction", "0.9999"], "--fit-fraction"),
    (["--fit-fraction", "1e-9"], "--fit-fraction"),
    (["--segment-s", "nan", "--out", "OUT"], "--segment-s"),
    (["--segment-s", "inf", "--out", "OUT"], "--segment-s"),
    (["--band-hz", "1e-9"], "band_hz"),
])
def test_bad_identify_options(argv, words, log_csv, tmp_path, capsys):
    argv = [str(tmp_path) if a == "OUT" else a for a in argv]
    assert main(["identify", str(log_csv), *argv]) == 2
    assert words in _err(capsys)


@pytest.mark.parametrize("argv, words", [
    (["sweep", "hyd-step", "--perturb", "mass_scale=0.1", "--samples", "2", "--seed", "-1"],
     "--seed"),
    (["sweep", "hyd-step", "--grid", "k_pos=1:2:2", "--workers", "0"], "--workers"),
    (["run", "hyd-step", "--set", "k_pos=1000", "--set", "k_pos=2000"], "k_pos"),
    (["run", "hyd-step", "--no-such-flag"], "--no-such-flag"),
])
def test_bad_options_one_line(argv, words, tmp_path, capsys, monkeypatch):
    _no_work(monkeypatch, "jointlab.simulate.simulate", "jointlab.sweep.backends.run_backend")
    assert main([*argv, "--out", str(tmp_path / "o")] if argv[0] == "sweep" else argv) == 2
    assert words in _err(capsys)


def test_a_huge_bad_value_is_not_echoed_in_full(capsys):
    big = "9" * 100_000 + "x"
    for argv in (["run", "hyd-step", "--set", f"k_pos={big}"],
                 ["run", "hyd-step", "--set", f"{big}=1"],
                 ["sweep", "hyd-step", "--grid", f"k_pos={big}", "--out", "o"],
                 ["identify", "x.csv", "--band-hz", big]):
        assert main(argv) == 2
        err = _err(capsys)
        assert len(err) < 600 and "characters" in err
