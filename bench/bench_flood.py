"""Overload: the e-stop and the encoder-PID loop behind floods of plans, against a real mosquitto.

Three runs of the same robot (simulated, real-time, its MQTT link as ``gridcourier runtime``
wires it), each trial the same: the robot drives; a separate process (the attacker and the
operator, as they would be: not the robot's process) sends a flood to the robot's ``plan`` topic
on one connection and, at once, an e-stop on ``cmd`` on another; measured from the e-stop's
publish (in that process) to both motors at zero (in the robot's), on the system-wide monotonic
clock both share.

- baseline: no flood (the e-stop alone);
- 10 maximum-size plans (just under ``MAX_PLAN_BYTES``: 65,536 moves and a 256x256 course);
- 3,000 small junk plans.

The PID loop's period error (|period - 20 ms|) is recorded over each run. Targets (issue 11):
e-stop p99 under 100 ms and within 2x of the baseline's; PID period error p99 under 2 ms.
Percentiles are the standard library's (see ``common.percentile``).

Run: python bench/bench_flood.py [--trials 20]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import random
import statistics
import sys
import time
from pathlib import Path
from tempfile import TemporaryDirectory

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT))

from common import machine  # noqa: E402
from common import percentile as pct  # noqa: E402
from mosquitto import mosquitto  # noqa: E402
from robots import start_on_broker  # noqa: E402

from gridcourier.grid import Direction  # noqa: E402
from gridcourier.mqtt import connection  # noqa: E402
from gridcourier.mqtt_url import BrokerAddress  # noqa: E402
from gridcourier.protocol import MAX_PLAN_BYTES, Plan, topic  # noqa: E402

ROBOT = "flood"


def max_size_plan(seed: int) -> bytes:
    """A plan document just under MAX_PLAN_BYTES: 65,536 moves and a 256x256 course a third blocked."""
    rng = random.Random(seed)
    cells = [[r, c] for r in range(256) for c in range(256) if (r, c) not in ((0, 0), (255, 255))]
    obstacles: list[list[int]] = []
    doc = {"array": ["2", "3"] * 32_768, "plan_id": f"big-{seed}",
           "course": {"rows": 256, "cols": 256, "source": [0, 0], "destination": [255, 255],
                      "obstacles": obstacles}}
    size = len(json.dumps(doc))
    for cell in rng.sample(cells, len(cells)):
        size += len(json.dumps(cell)) + 2
        if size > MAX_PLAN_BYTES - 64:
            break
        obstacles.append(cell)
    raw = json.dumps(doc).encode()
    assert len(raw) <= MAX_PLAN_BYTES, len(raw)
    return raw


def junk_plans(n: int) -> list[bytes]:
    """Small plans that are each wrong in one way."""
    kinds = [b'{"array": ["9"]}', b'{"array": "2"}', b"not json", b'{"array": [[[[[["2"]]]]]]}',
             b'{"array": ["2"], "heading": 7}', b'{"array": [' + b"9" * 40 + b"]}"]
    return [kinds[i % len(kinds)] for i in range(n)]


async def sender(port: int, kind: str) -> None:
    """The child process: on each line ``go`` on stdin, send the flood then the e-stop; print when."""
    flood = {"none": [], "big": [max_size_plan(i) for i in range(10)], "junk": junk_plans(3000)}[kind]
    address = BrokerAddress.parse(f"mqtt://127.0.0.1:{port}")
    loop = asyncio.get_running_loop()
    async with connection(address) as flooder, connection(address) as operator:
        print("ready", flush=True)
        while (await loop.run_in_executor(None, sys.stdin.readline)).strip() == "go":
            for payload in flood:
                await flooder.publish(topic(ROBOT, "plan"), payload, qos=0)
            t0 = time.monotonic()
            await operator.publish(topic(ROBOT, "cmd"), b'{"command": "estop"}', qos=1)
            print(f"{t0!r}", flush=True)


async def run(port: int, kind: str, trials: int) -> tuple[list[float], list[float]]:
    """E-stop latencies and PID period errors over ``trials``, each behind the flood ``kind``."""
    on = await start_on_broker(port, ROBOT, record_periods=True)
    service, sim, task = on.service, on.sim, on.task
    child = await asyncio.create_subprocess_exec(sys.executable, __file__, "--sender", str(port), kind,
                                                 stdin=asyncio.subprocess.PIPE,
                                                 stdout=asyncio.subprocess.PIPE)
    assert child.stdin is not None and child.stdout is not None
    assert (await child.stdout.readline()).strip() == b"ready"
    latencies: list[float] = []
    for i in range(trials):
        service.command("resume")
        drive = Plan(directions=(Direction.RIGHT,) * 50, start=service.cell, plan_id=f"drive-{i}")
        service.submit_plan(drive, "bench")
        while sim.duty == (0.0, 0.0):
            await asyncio.sleep(0.001)
        await asyncio.sleep(0.05)
        child.stdin.write(b"go\n")
        await child.stdin.drain()
        while sim.duty != (0.0, 0.0):
            await asyncio.sleep(0.0005)
        stopped = time.monotonic()
        sent = float((await child.stdout.readline()).decode())
        latencies.append(stopped - sent)
        while not service.intake_idle:  # let the flood drain, so trials do not overlap
            await asyncio.sleep(0.01)
        await asyncio.sleep(0.2)
    child.stdin.close()
    await child.wait()
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
    errors = [abs(p - 0.02) for p in service.controller.stats.periods_s[5:]]
    return latencies, errors


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--sender", nargs=2, metavar=("PORT", "KIND"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    if args.sender:
        asyncio.run(sender(int(args.sender[0]), args.sender[1]))
        return 0
    big = max_size_plan(0)
    rows = []
    with TemporaryDirectory() as tmp, mosquitto(Path(tmp)) as port:
        for name, kind in (("no flood (baseline)", "none"), ("10 maximum-size plans", "big"),
                           ("3,000 small junk plans", "junk")):
            lat, err = asyncio.run(run(port, kind, args.trials))
            rows.append((name, lat, err))
    base_p99 = pct(rows[0][1], 0.99)
    print(f"# e-stop behind plan floods, {machine()}, {args.trials} trials each, "
          f"max plan {len(big):,} bytes")
    print("| flood | e-stop median ms | p99 ms | p99 / baseline | PID period error median ms | p99 ms |")
    print("|---|---|---|---|---|---|")
    for name, lat, err in rows:
        print(f"| {name} | {1000 * statistics.median(lat):.1f} | {1000 * pct(lat, 0.99):.1f} | "
              f"{pct(lat, 0.99) / base_p99:.2f}x | {1000 * statistics.median(err):.3f} | "
              f"{1000 * pct(err, 0.99):.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
