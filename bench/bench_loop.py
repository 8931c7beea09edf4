"""The whole loop's latencies on loopback, with baselines measured in the same run.

1. Plan published over MQTT -> first motor command on the (simulated) robot; baseline: a plain
   MQTT publish-to-receive round trip.
2. Blob server: GET and PUT latency and throughput for a bounded load (one client, N requests);
   baseline: the standard library's http.server answering a fixed body.

Run: python bench/bench_loop.py [--plans 50] [--requests 2000]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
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

import aiomqtt  # noqa: E402
import httpx  # noqa: E402
from blob_fixture import blob_server  # noqa: E402
from common import machine  # noqa: E402
from common import percentile as pct  # noqa: E402
from http_fixture import Reply, Script, http_server  # noqa: E402
from mosquitto import mosquitto  # noqa: E402
from robots import start_on_broker  # noqa: E402

from gridcourier.mqtt_url import SOCKET_OPTIONS  # noqa: E402
from gridcourier.protocol import Plan, topic  # noqa: E402

PLAN = b'{"array": ["2", "2", "3"]}'


async def publish_to_motor(port: int, plans: int) -> tuple[list[float], list[float]]:
    on = await start_on_broker(port, "bench")
    service, sim, task = on.service, on.sim, on.task
    loop = asyncio.get_running_loop()
    lat, rtt = [], []
    async with aiomqtt.Client("127.0.0.1", port, socket_options=SOCKET_OPTIONS) as client:
        await client.subscribe("bench/echo", qos=1)
        for i in range(plans):
            plan = Plan(directions=(2,), start=service.cell, plan_id=f"p{i}")  # type: ignore[arg-type]
            t0 = loop.time()
            await client.publish(topic("bench", "plan"), plan.to_json(), qos=1)
            while sim.duty == (0.0, 0.0):
                await asyncio.sleep(0.0005)
            lat.append(loop.time() - t0)
            service.command("estop")
            service.command("resume")
            t1 = loop.time()
            await client.publish("bench/echo", b"x", qos=1)
            async for _ in client.messages:
                break
            rtt.append(loop.time() - t1)
            # a random phase against the 50 Hz control loop, so its period shows in the spread
            await asyncio.sleep(0.05 + random.uniform(0.0, 0.02))
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
    return lat, rtt


def http_load(base: str, requests: int, blob_path: str | None) -> tuple[list[float], float]:
    """GET ``requests`` times; latencies and requests per second."""
    lat = []
    with httpx.Client(base_url=base) as http:
        path = blob_path or "/"
        t0 = time.perf_counter()
        for _ in range(requests):
            t = time.perf_counter()
            response = http.get(path)
            lat.append(time.perf_counter() - t)
            response.raise_for_status()
        wall = time.perf_counter() - t0
    return lat, requests / wall


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--plans", type=int, default=50)
    parser.add_argument("--requests", type=int, default=2000)
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    with TemporaryDirectory() as tmp, mosquitto(Path(tmp)) as port:
        lat, rtt = asyncio.run(publish_to_motor(port, args.plans))
    with TemporaryDirectory() as tmp, blob_server(Path(tmp) / "b.sqlite3") as base:
        location = httpx.post(f"{base}/api/jsonBlob", content=PLAN,
                              headers={"Content-Type": "application/json"}).headers["Location"]
        path = "/api/" + location.split("/api/")[1]
        get_lat, get_rps = http_load(base, args.requests, path)
        with httpx.Client(base_url=base) as http:
            put_lat = []
            for _ in range(args.requests // 4):
                t = time.perf_counter()
                http.put(path, content=PLAN, headers={"Content-Type": "application/json"}).raise_for_status()
                put_lat.append(time.perf_counter() - t)
    with http_server(Script([Reply(200, PLAN, {"Content-Type": "application/json"})])) as base:
        base_lat, base_rps = http_load(base, args.requests, None)
    ms = [v * 1000 for v in lat]
    rtt_ms = [v * 1000 for v in rtt]
    print(f"# Loop latencies, {machine()}")
    print("| measure | p50 ms | p99 ms | worst ms | samples | rate |")
    print("|---|---|---|---|---|---|")
    print(f"| plan publish to first motor command | {statistics.median(ms):.2f} | {pct(ms, 0.99):.2f} | "
          f"{max(ms):.2f} | {len(ms)} | |")
    print(f"| baseline: MQTT publish to receive | {statistics.median(rtt_ms):.2f} | "
          f"{pct(rtt_ms, 0.99):.2f} | {max(rtt_ms):.2f} | {len(rtt_ms)} | |")
    for name, values, rate in (("blob server GET", get_lat, f"{get_rps:.0f} req/s"),
                               ("blob server PUT", put_lat, ""),
                               ("baseline: http.server GET", base_lat, f"{base_rps:.0f} req/s")):
        v = [x * 1000 for x in values]
        print(f"| {name} | {statistics.median(v):.2f} | {pct(v, 0.99):.2f} | {max(v):.2f} | {len(v)} "
              f"| {rate} |")
    print(f"\nratios: publish-to-motor p99 / MQTT p99 = {pct(ms, 0.99) / pct(rtt_ms, 0.99):.1f}; "
          f"blob GET throughput / http.server = {get_rps / base_rps:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
