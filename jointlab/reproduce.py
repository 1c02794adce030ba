"""``jointlab reproduce``: every registered experiment, extra variants, one HTML report."""

from __future__ import annotations

import shutil
from pathlib import Path

from jointlab import experiments
from jointlab.errors import JointlabError
from jointlab.experiments.spec import PAPER_TITLES
from jointlab.figures import svg_path
from jointlab.plants import PLANTS
from jointlab.report import UNEXPLAINED

#: variants beyond the defaults: (experiment, overrides, label, metrics expected to fail, why)
VARIANTS = (
    ("hyd-step", {"valve_ratio": 1.0}, "valve_ratio=1", ("t90_s",),
     "The paper's gains with the printed B taken in controller units: the servo gives only "
     "half the torque asked, the step takes ~230 ms. This is the contradiction valve_ratio "
     "resolves."),
    ("hyd-stiffness", {"valve_ratio": 1.0}, "valve_ratio=1", ("stiffness_nm_per_rad",),
     "Same, stiffness: ~2,300 N m/rad instead of 4,600."),
    ("hyd-gravity-hold", {"gravity_model": "load-cell"}, "gravity_model=load-cell",
     ("max_window_velocity_rad_s",),
     "Gravity compensation with the true support torque: the P servo delivers only its DC "
     "gain (~92 %) of it against the leakage d2, and the limb sinks."),
    ("tbvc-velocity", {"gravity_model_error": 0.2, "tau_des_nm": (1.0, 3.0, 5.0, 10.0)},
     "gravity_model_error=0.2", ("contact_torque_error_ratio",),
     "The issue's free-motion claim with the gravity model 20 % high, tau_des 1 to 10 N m: "
     "the proposed mode still holds omega_des. At rest on the hand TBVC then sets 1.2 "
     "tau_grav + tau_des, so the contact torque misses gravity + tau_des by 0.2 tau_grav, by "
     "design."),
    ("tbvc-velocity", {"kp": 0.08, "ki": 8.0, "kd_ref": 10.0, "kdt": 0.0}, "plain-PI",
     ("velocity_rms_error_rel",),
     "The paper's plain PI LLTC (no torque-rate damping): the 45 Hz gear mode caps K_p at "
     "~0.1 A/(N m), the slow torque loop lets the forearm overshoot omega_des after release, "
     "and at tau_des = 1 N m, omega_des >= 0.6 rad/s the error is 8-13 %."),
)


def _variants() -> list[tuple[str, dict, str, tuple[str, ...], str]]:
    out: list[tuple[str, dict, str, tuple[str, ...], str]] = [
        (n, {}, "default", (), "") for n in experiments.names()]
    out += list(VARIANTS)
    if "hydraulic-physical" in PLANTS:
        for n in experiments.names():
            exp = experiments.get(n)
            keys = {p.name for p in exp.params}
            if n.startswith("hyd-") and "plant" in keys and n != "hyd-bode":
                out.append((n, {"plant": "hydraulic-physical"}, "plant=hydraulic-physical",
                            (), "The same experiment on the physical valve/chamber/linkage "
                            "plant."))
    return out


def plant_variants(plants: tuple[str, ...]) -> list[tuple[str, dict, str, tuple[str, ...], str]]:
    """``reproduce --plant``: each hyd-* experiment on each of ``plants`` (e.g. a model
    file), as the runs of ``_variants``."""
    out: list[tuple[str, dict, str, tuple[str, ...], str]] = []
    for plant in plants:
        label = f"plant={Path(plant).name}"
        for n in experiments.names():
            if n.startswith("hyd-") and "plant" in {p.name for p in experiments.get(n).params}:
                out.append((n, {"plant": plant}, label, (),
                            f"The same experiment on the plant {Path(plant).name}."))
    return out


#: the sensing of the report's second column of claims (``--set sensing=ideal``)
IDEAL = {"sensing": "ideal"}


def takes_sensing(name: str, sets: dict) -> bool:
    """Whether run ``name`` with ``sets`` has a ``sensing`` key (its plant takes the option;
    every shipped experiment does, the limbs' too)."""
    return "sensing" in experiments.get(name).resolve(sets)


def ideal_result(name: str, sets: dict, realistic: experiments.Result | None = None
                 ) -> experiments.Result:
    """Run ``name`` with ``sets`` and ``--set sensing=ideal`` (no figures, no files). A run
    without a sensing key has ideal sensors already: ``realistic`` itself when given."""
    if realistic is not None and not takes_sensing(name, sets):
        return realistic
    return experiments.run_experiment(name, dict(sets) | IDEAL, plots=False)


def with_ideal(claims: list[dict], ideal: list[dict], sensing_key: bool = True) -> list[dict]:
    """The claim rows of a run with the same claims of its ideal-sensing run beside them:
    ours_ideal, holds_ideal, floor_ideal, at_floor_ideal; sensing_key: whether the run has
    a sensing key (False: both columns are one run). Rows in place, returned."""
    for c, ci in zip(claims, ideal, strict=True):
        if c["metric"] != ci["metric"]:
            raise ValueError(f"claims differ: {c['metric']!r} and {ci['metric']!r}")
        c.update(ours_ideal=ci["ours"], holds_ideal=ci["holds"],
                 floor_ideal=ci.get("floor"), at_floor_ideal=ci.get("at_floor", False),
                 sensing_key=sensing_key)
    return claims


def mark_expected(rows: list[dict], name: str, label: str, fails: tuple[str, ...],
                  note: str) -> list[dict]:
    """The claim rows of run ``name`` [``label``] marked for the report: ``variant``,
    ``expected`` (not among the variant's ``fails``), ``as_expected`` (and ``_ideal``) and
    ``why``: for a row meant to fail, the variant's reason ``note``; for a row that does not
    hold (either sensing) though meant to, its claim's ``why`` or ``UNEXPLAINED``; else
    empty. Rows in place, returned."""
    whys = {c.metric: c.why for c in experiments.get(name).claims}
    for c in rows:
        c["variant"] = label
        c["expected"] = c["metric"] not in fails
        c["as_expected"] = c["holds"] == c["expected"]
        if "holds_ideal" in c:
            c["as_expected_ideal"] = c["holds_ideal"] == c["expected"]
        fails_here = not c["holds"] or not c.get("holds_ideal", True)
        if not c["expected"]:
            c["why"] = note or UNEXPLAINED
        elif fails_here:
            c["why"] = whys.get(c["metric"]) or c.get("why") or UNEXPLAINED
        else:
            c["why"] = ""
    return rows


def section_title(name: str, label: str = "default") -> str:
    """A report section's title: our experiment, and the paper figure it follows (by title;
    the figure is ours, made after the paper's)."""
    exp = experiments.get(name)
    paper = PAPER_TITLES.get(exp.paper, f"paper {exp.paper}")
    title = f"{name}: {exp.title} (after {exp.figure} of \u201c{paper}\u201d)"
    return title if label == "default" else f"{title} [{label}]"


def run_variant(run: tuple[str, dict, str, tuple[str, ...], str], base: Path, out_dir: Path,
                ideal: bool = True) -> tuple[dict, list[dict]]:
    """One run of ``reproduce`` (an entry of ``_variants``: experiment, overrides, label,
    metrics expected to fail, why): its logs into a folder of ``base``, its figures copied
    into ``out_dir``; returns the report's section and the run's marked claim rows (with
    the ideal-sensing column when ``ideal``)."""
    name, sets, label, fails, note = run
    sub = base / (name if label == "default" else f"{name}__{label}")
    res = experiments.run_experiment(name, sets, out_dir=sub)
    figs = []
    for a in res.artifacts:
        if a.endswith(".png"):
            dst = out_dir / (Path(a).stem + ("" if label == "default" else f"__{label}")
                             + ".png").replace("=", "-")
            shutil.copyfile(a, dst)
            if svg_path(a).is_file():
                shutil.copyfile(svg_path(a), svg_path(dst))
            figs.append(str(dst))
    exp = experiments.get(name)
    section = {"title": section_title(name, label), "metrics": res.metrics,
               "figures": figs, "note": note or exp.description,
               "bounds": {c.metric: (c.lo, c.hi) for c in exp.claims}}
    if ideal:
        with_ideal(res.claims, ideal_result(name, sets, res).claims,
                   takes_sensing(name, sets))
    return section, mark_expected(res.claims, name, label, fails, note)


def reproduce(out_dir: Path, progress: bool = True, keep_runs: bool = False,
              plants: tuple[str, ...] = (), ideal: bool = True) -> Path:
    """Run everything into ``out_dir``; returns the path of index.html. The runs' logs
    (CSV, ~170 MB) go to ``out_dir/runs`` with ``keep_runs``, else to a temporary folder
    that is removed (the report keeps the figures, metrics and claims). plants: extra
    hydraulic plants (names or model files) each hyd-* experiment also runs on. ideal: each
    run with a sensing key runs again with ``sensing=ideal`` (no figures, no logs) for the
    claims' second column (``with_ideal``); the default sensing is the first."""
    import contextlib
    import tempfile

    from tqdm import tqdm

    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise JointlabError(f"--out {str(out_dir)!r} exists and is not a folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    sections, claims = [], []
    runs = _variants() + plant_variants(plants)
    with contextlib.ExitStack() as stack:
        base = out_dir / "runs" if keep_runs else Path(stack.enter_context(
            tempfile.TemporaryDirectory(dir=out_dir, prefix=".runs-")))
        for run in tqdm(runs, desc="reproduce", unit="exp", disable=not progress):
            section, rows = run_variant(run, base, out_dir, ideal)
            sections.append(section)
            claims += rows
    from jointlab.report import write_report

    return write_report(out_dir, sections, claims, PAPER_TITLES)


def claim_summary(claims: list[dict]) -> list[str]:
    """Lines for the terminal: how many claims hold where the papers are meant to be
    reproduced, how many rows come out as expected, and each row that does not."""
    meant = [c for c in claims if c.get("expected", True)]
    lines = [f"claims: {sum(c['holds'] for c in meant)} of {len(meant)} hold in the variants "
             f"meant to reproduce the papers; {sum(c['as_expected'] for c in claims)} of "
             f"{len(claims)} rows as expected (known contradictions are expected to fail)"]
    if claims and all("holds_ideal" in c for c in claims):
        lines.append(f"claims with sensing=ideal: {sum(c['holds_ideal'] for c in meant)} of "
                     f"{len(meant)} hold; {sum(c['as_expected_ideal'] for c in claims)} of "
                     f"{len(claims)} rows as expected")
    floor = [c for c in claims if c.get("at_floor")]
    if floor:
        lines.append(f"{len(floor)} claim value(s) at their sensor floor (the sensor cannot "
                     "tell them from a reading of nothing): " + ", ".join(
                         f"{c['experiment']} [{c['variant']}] {c['metric']}" for c in floor))
    for c in claims:
        if not c["as_expected"]:
            lines.append(f"  NOT AS EXPECTED: {c['experiment']} [{c['variant']}] {c['metric']} "
                         f"= {c['ours']!r}, bounds {c['bounds']}"
                         + (f": {c['why']}" if c.get("why") else ""))
        if not c.get("as_expected_ideal", True):
            lines.append(f"  NOT AS EXPECTED with sensing=ideal: {c['experiment']} "
                         f"[{c['variant']}] {c['metric']} = {c['ours_ideal']!r}, bounds "
                         f"{c['bounds']}" + (f": {c['why']}" if c.get("why") else ""))
    return lines
