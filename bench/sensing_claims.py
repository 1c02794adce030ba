"""Every paper claim of ``jointlab reproduce`` with realistic and with ideal sensing.

    python bench/sensing_claims.py OUT.json [--markdown OUT.md]

Runs each reproduce run (defaults and variants) with the default sensing and with
``--set sensing=ideal`` (``jointlab.reproduce.ideal_result``, the report's two columns), and
writes every metric of both and each claim's value and verdict side by side (the table in
docs/sensing.md comes from it). Exit code 1 if a claim that holds
with ideal sensing fails with realistic sensing.
"""

from __future__ import annotations

import argparse
import json
import math
import sys


def _f(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return str(v)
    return f"{v:.4g}"


def main(argv: list[str] | None = None) -> int:
    from jointlab import experiments
    from jointlab.errors import json_safe
    from jointlab.reproduce import _variants, ideal_result, takes_sensing, with_ideal

    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--markdown", default=None)
    a = ap.parse_args(argv)
    runs = {}
    rows = []
    lost = 0
    for name, sets, label, _f2, _n in _variants():
        # the same pair of runs as the report's two columns (jointlab.reproduce)
        real = experiments.run_experiment(name, sets, plots=False)
        ideal = ideal_result(name, sets, real)
        key = f"{name}[{label}]"
        runs[key] = {"ideal": ideal.metrics, "realistic": real.metrics}
        for c in with_ideal(real.claims, ideal.claims, takes_sensing(name, sets)):
            rows.append({"run": key, "metric": c["metric"], "bounds": c["bounds"],
                         "ideal": c["ours_ideal"], "realistic": c["ours"],
                         "holds_ideal": c["holds_ideal"], "holds_realistic": c["holds"],
                         "at_floor_realistic": c["at_floor"]})
            lost += c["holds_ideal"] and not c["holds"]
        print(key, flush=True)
    with open(a.out, "w") as f:
        json.dump(json_safe({"runs": runs, "claims": rows}), f, indent=1)
    if a.markdown:
        lines = ["| run | claim metric | bounds | ideal | realistic | holds (ideal / realistic) |",
                 "| --- | --- | --- | --- | --- | --- |"]
        for r in rows:
            yn = " / ".join("yes" if r[k] else "NO" for k in ("holds_ideal", "holds_realistic"))
            lines.append(f"| {r['run']} | {r['metric']} | {r['bounds']} | {_f(r['ideal'])} | "
                         f"{_f(r['realistic'])} | {yn} |")
        with open(a.markdown, "w") as f:
            f.write("\n".join(lines) + "\n")
    held = sum(r["holds_realistic"] for r in rows)
    print(f"{held}/{len(rows)} claims hold with realistic sensing "
          f"({sum(r['holds_ideal'] for r in rows)} with ideal); {lost} lost")
    return 1 if lost else 0


if __name__ == "__main__":
    sys.exit(main())
