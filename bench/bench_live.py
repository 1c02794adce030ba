"""Benchmark: the 1 kHz loop's lateness without and with the live view (a Foxglove client
subscribed, in its own process, as Foxglove would be). Prints one JSON object.

Both runs hold hyd-step's controller at 0.5 rad on the in-process hydraulic joint
(``run_case``, MCAP log on), in alternating blocks of ``--block-s`` (default 2 s; load from
other processes falls on both alike), ``--seconds`` each (default 30). ``live``: the same
with a ``LiveView`` as a sink (100 Hz) and a WebSocket client subscribed to /joint_states and
/jointlab/cycle. Lateness is
wake-up minus deadline [s]; ``ratio`` is live / without per percentile.

``--client URL`` runs the client alone (the benchmark starts it so): it prints the messages
it received when stdin closes.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from jointlab import experiments
from jointlab.hw.driver import InProcessDriver
from jointlab.hw.loop import percentiles
from jointlab.hw.runner import run_case
from jointlab.live import LiveView
from jointlab.log.ros2 import joint_names
from jointlab.trajectories import Hold


async def _client(url: str) -> int:
    import websockets

    n = 0
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"]) as ws:
        loop = asyncio.get_running_loop()
        stdin_closed = loop.run_in_executor(None, sys.stdin.read)
        subscribed = False
        while not stdin_closed.done():
            try:
                data = await asyncio.wait_for(ws.recv(), 0.2)
            except TimeoutError:
                continue
            if isinstance(data, str) and not subscribed:
                msg = json.loads(data)
                if msg["op"] == "advertise":
                    subs = [{"id": c["id"], "channelId": c["id"]} for c in msg["channels"]]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    subscribed = True
                    print("subscribed", flush=True)
            elif isinstance(data, bytes):
                n += 1
    return n


def block(seconds: float, log_dir: Path, live: LiveView | None):
    case = experiments.build_cases("hyd-step").cases[0]
    case = type(case)(**{**case.__dict__, "reference": Hold(0.5), "duration": seconds})
    res = run_case(case, InProcessDriver(case.plant), seconds, mcap_path=log_dir / "b.mcap",
                   sinks=() if live is None else (live,))
    return res, res.log["lateness_s"]


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="seconds of each run")
    ap.add_argument("--block-s", type=float, default=2.0, help="seconds of each block")
    ap.add_argument("--client", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.client:
        print(json.dumps({"messages": asyncio.run(_client(args.client))}), flush=True)
        return {}
    case = experiments.build_cases("hyd-step").cases[0]
    live = LiveView("127.0.0.1", 0, joint_names(case.plant), 1e-3)
    client = subprocess.Popen([sys.executable, __file__, "--client", live.url],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert client.stdout is not None and client.stdin is not None
    client.stdout.readline()  # "subscribed"
    t_end = time.time() + 10
    while not live.subscribed() and time.time() < t_end:
        time.sleep(0.01)
    n_blocks = max(1, int(round(args.seconds / args.block_s)))
    runs: dict[str, dict] = {k: {"late": [], "overruns": 0, "skipped": 0, "cycles": 0,
                                 "stops": []} for k in ("without", "live")}
    with tempfile.TemporaryDirectory() as d:
        for _ in range(n_blocks):
            for key, sink in (("without", None), ("live", live)):
                res, late = block(args.block_s, Path(d), sink)
                r = runs[key]
                r["late"].append(late)
                r["overruns"] += res.overruns
                r["skipped"] += res.skipped
                r["cycles"] += res.cycles
                if res.stopped:
                    r["stops"].append(res.reason)
    client.stdin.close()
    received = json.loads(client.stdout.read().strip().splitlines()[-1])["messages"]
    client.wait(timeout=10)
    stats = live.close()
    out: dict = {"benchmark": "live", "seconds_each": args.block_s * n_blocks, "period_s": 1e-3,
                 "cpus": os.cpu_count(), "load_avg_1min": os.getloadavg()[0],
                 "live_view": {**stats, "client_messages_received": received}}
    for key, r in runs.items():
        out[key] = {"lateness": percentiles(np.concatenate(r["late"])),
                    "overruns": r["overruns"], "skipped_cycles": r["skipped"],
                    "cycles": r["cycles"], "safety_stops": r["stops"]}
    a, b = out["without"]["lateness"], out["live"]["lateness"]
    out["ratio_live_over_without"] = {k: (b[k] / a[k] if a[k] > 0 else None) for k in a}
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
