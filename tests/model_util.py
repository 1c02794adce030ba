"""A small model file for the tests (no tests here): hydraulic-paper identified from a short
ident-valve run with the default (realistic) sensors and no extra sensor noise, by output
error with the delay found from the data, saved as ``jointlab identify --save`` does."""

from __future__ import annotations

from pathlib import Path

from jointlab.experiments import run_experiment
from jointlab.ident.logs import load_log
from jointlab.ident.model_file import model_document, save_model
from jointlab.ident.output_error import fit_output_error


def paper_model(folder: Path) -> Path:
    """Write ``folder/paper.json`` (3 s of ident-valve, the fit on all of it); its path."""
    res = run_experiment("ident-valve", {"duration_s": 3, "tau_noise_nm": 0.0,
                                         "theta_noise_rad": 0.0},
                         out_dir=folder, plots=False)
    csv = folder / "ident-valve_valve.csv"
    rec = load_log(res.logs["valve"])
    m = fit_output_error(rec).model
    doc = model_document(m, rec, csv, {}, {"samples": len(rec)}, 1.0, "tests/model_util.py")
    return save_model(folder / "paper.json", doc)
