"""Each run of ``jointlab reproduce`` (every experiment's defaults and every variant), one
test each so that the two workers share them: the run makes its report section (figures
copied beside the page) and its claim rows; every hydraulic claim comes out as expected with
the default, realistic sensors. The report written from such runs is tested on a few of them
in test_cli.py (``test_reproduce_writes_report``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from jointlab import experiments
from jointlab.reproduce import _variants, run_variant

RUNS = _variants()


@pytest.mark.parametrize("run", RUNS, ids=[f"{r[0]}[{r[2]}]" for r in RUNS])
def test_each_reproduce_run_makes_its_section_and_rows(run, tmp_path):
    name, sets, label, fails, _ = run
    section, rows = run_variant(run, tmp_path / "runs", tmp_path, ideal=False)
    exp = experiments.get(name)
    assert [c["metric"] for c in rows] == [c.metric for c in exp.claims]  # (some have none)
    assert all(c["variant"] == label and c["expected"] == (c["metric"] not in fails)
               for c in rows)
    if exp.plot is not None:
        assert section["figures"]
    for f in section["figures"]:
        assert Path(f).parent == tmp_path and Path(f).is_file()
    # with the default realistic sensors every hyd claim holds: the holds' stillness is read
    # from the encoder angle (at its floor, docs/sensing.md), hyd-bode's fit by output error
    # with the delay (docs/identification.md); a variant's known contradiction fails
    if name.startswith("hyd"):
        assert rows and all(c["as_expected"] for c in rows), [
            (c["metric"], c["ours"], c["bounds"]) for c in rows if not c["as_expected"]]
