"""Every paper claim of ``jointlab reproduce`` with realistic and with ideal sensing.

    python bench/sensing_claims.py OUT.json [--markdown OUT.md]

Runs each reproduce run (defaults and variants) twice, ``--set sensing=realistic`` and
``--set sensing=ideal``, and writes every metric of both and each claim's value and verdict
side by side (the table in docs/sensing.md comes from it). Exit code 1 if a claim that holds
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
    from jointlab.reproduce import _variants

    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--markdown", default=None)
    a = ap.parse_args(argv)
    runs = {}
    rows = []
    lost = 0
    for name, sets, label, _f2, _n in _variants():
        res = {s: experiments.run_experiment(name, dict(sets) | {"sensing": s}, plots=False)
               for s in ("ideal", "realistic")}
        key = f"{name}[{label}]"
        runs[key] = {s: r.metrics for s, r in res.items()}
        for ci, cr in zip(res["ideal"].claims, res["realistic"].claims, strict=True):
            rows.append({"run": key, "metric": ci["metric"], "bounds": ci["bounds"],
                         "ideal": ci["ours"], "realistic": cr["ours"],
                         "holds_ideal": ci["holds"], "holds_realistic": cr["holds"]})
            lost += ci["holds"] and not cr["holds"]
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
