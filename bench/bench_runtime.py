"""Runtime timing against a real mosquitto: the PID loop's period error while telemetry flows, and
e-stop command to motors at zero. Baselines in the same run: a bare 50 Hz asyncio loop, and a plain
MQTT publish-to-receive round trip.

Run: python bench/bench_runtime.py [--seconds 60] [--estops 50]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import statistics
import sys
from pathlib import Path
from tempfile import TemporaryDirectory

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT))

import aiomqtt  # noqa: E402
from common import machine  # noqa: E402
from common import percentile as pct  # noqa: E402
from mosquitto import mosquitto  # noqa: E402
from robots import start_on_broker  # noqa: E402

from gridcourier.mqtt_url import SOCKET_OPTIONS  # noqa: E402
from gridcourier.protocol import Plan, topic  # noqa: E402
from gridcourier.runtime.hardware.sim import SimRobot  # noqa: E402
from gridcourier.runtime.link.mqtt_link import MqttLink  # noqa: E402
from gridcourier.runtime.service import RobotService  # noqa: E402


async def bare_loop(seconds: float) -> list[float]:
    """The baseline: a 50 Hz loop on absolute deadlines doing nothing."""
    loop = asyncio.get_running_loop()
    start = last = loop.time()
    periods = []
    k = 0
    while loop.time() - start < seconds:
        k += 1
        await asyncio.sleep(max(0.0, start + k * 0.02 - loop.time()))
        now = loop.time()
        periods.append(now - last)
        last = now
    return periods


async def start_robot(port: int, robot: str
                      ) -> tuple[RobotService, SimRobot, MqttLink, asyncio.Task[None]]:
    on = await start_on_broker(port, robot, telemetry_hz=20, record_periods=True)
    return on.service, on.sim, on.link, on.task


async def pid_timing(port: int, seconds: float) -> list[float]:
    service, _, _, task = await start_robot(port, "bench-pid")
    serpentine = (["2"] * 8 + ["3"] + ["0"] * 8 + ["3"]) * 10
    async with aiomqtt.Client("127.0.0.1", port, socket_options=SOCKET_OPTIONS) as client:
        await client.subscribe(topic("bench-pid", "telemetry"))
        plan = Plan.from_dict({"array": serpentine}).to_json()
        await client.publish(topic("bench-pid", "plan"), plan, qos=1)
        received = 0
        async with asyncio.timeout(seconds + 5):
            async for _ in client.messages:
                received += 1
                if received >= seconds * 20:
                    break
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
    print(f"telemetry messages received: {received}")
    return service.controller.stats.periods_s[5:]


async def estop_latency(port: int, trials: int) -> tuple[list[float], list[float]]:
    service, sim, _, task = await start_robot(port, "bench-estop")
    loop = asyncio.get_running_loop()
    lat, rtt = [], []
    async with aiomqtt.Client("127.0.0.1", port, socket_options=SOCKET_OPTIONS) as client:
        await client.subscribe("bench/echo", qos=1)
        for i in range(trials):
            service.command("resume")
            plan = Plan(directions=(2,) * 3, start=service.cell, plan_id=f"e{i}")  # type: ignore[arg-type]
            service.submit_plan(plan, "bench")
            while sim.duty == (0.0, 0.0):
                await asyncio.sleep(0.001)
            t0 = loop.time()
            await client.publish(topic("bench-estop", "cmd"), '{"command": "estop"}', qos=1)
            while sim.duty != (0.0, 0.0):
                await asyncio.sleep(0.0005)
            lat.append(loop.time() - t0)
            t1 = loop.time()
            await client.publish("bench/echo", b"x", qos=1)
            async for _ in client.messages:
                break
            rtt.append(loop.time() - t1)
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
    return lat, rtt


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--estops", type=int, default=50)
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    with TemporaryDirectory() as tmp, mosquitto(Path(tmp)) as port:
        base = asyncio.run(bare_loop(min(args.seconds, 20.0)))
        periods = asyncio.run(pid_timing(port, args.seconds))
        lat, rtt = asyncio.run(estop_latency(port, args.estops))
    err = [abs(p - 0.02) * 1000 for p in periods]
    base_err = [abs(p - 0.02) * 1000 for p in base]
    print(f"# Runtime timing, {machine()}")
    print("| measure | p50 | p99 | worst | samples |")
    print("|---|---|---|---|---|")
    print(f"| PID period error, ms (50 Hz, telemetry 20 Hz to mosquitto) | {statistics.median(err):.3f} | "
          f"{pct(err, 0.99):.3f} | {max(err):.3f} | {len(err)} |")
    print(f"| baseline: bare 50 Hz asyncio loop, ms | {statistics.median(base_err):.3f} | "
          f"{pct(base_err, 0.99):.3f} | {max(base_err):.3f} | {len(base_err)} |")
    lat_ms = [v * 1000 for v in lat]
    rtt_ms = [v * 1000 for v in rtt]
    print(f"| e-stop command to motors at zero, ms | {statistics.median(lat_ms):.2f} | "
          f"{pct(lat_ms, 0.99):.2f} | {max(lat_ms):.2f} | {len(lat_ms)} |")
    print(f"| baseline: MQTT publish to receive, ms | {statistics.median(rtt_ms):.2f} | "
          f"{pct(rtt_ms, 0.99):.2f} | {max(rtt_ms):.2f} | {len(rtt_ms)} |")
    print(f"\nratios: PID p99 / bare-loop p99 = {pct(err, 0.99) / max(pct(base_err, 0.99), 1e-6):.1f}; "
          f"e-stop p99 / MQTT p99 = {pct(lat_ms, 0.99) / max(pct(rtt_ms, 0.99), 1e-6):.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
