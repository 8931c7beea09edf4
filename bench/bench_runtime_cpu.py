"""The runtime's own CPU use while it drives and publishes telemetry (issue 13): a Pi has one slow
core to spare.

Three processes, as on a robot: the runtime (``gridcourier runtime``, its real backend client:
``rgpio`` for lgpio, ``pigpio`` for pigpio), an emulated GPIO daemon with the simulated physics
behind its pins (tests/fake_rgpiod.py or tests/fake_pigpiod.py, and runtime/hardware/sim.py, in a helper
process of their own) and mosquitto. The runtime drives a long plan from the broker, publishes
telemetry at 10 Hz, and its process's CPU time (every thread's run time in the scheduler's
nanoseconds, /proc/PID/task/*/schedstat; user + system ticks where the kernel keeps none) is read
over a window of driving. Baseline in the same run: a bare 50 Hz asyncio loop (sleep to the next
period, nothing else) in a process of its own, over the same window.

Target: under 2% of one core (0.02 CPU s per s of driving). Medians of five windows of one drive:
a single window swings by a quarter on a 2-core machine shared with the daemon and the broker.

Run: python bench/bench_runtime_cpu.py [--seconds 20] [--backend lgpio|pigpio|both]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

from common import machine  # noqa: E402
from mosquitto import mosquitto  # noqa: E402

EXE = str(Path(sys.executable).parent / "gridcourier")
TICK_S = os.sysconf("SC_CLK_TCK")

BARE_LOOP = """
import asyncio, time
async def main():
    loop = asyncio.get_running_loop()
    t = loop.time()
    while True:
        t += 0.02
        await asyncio.sleep(max(0.0, t - loop.time()))
asyncio.run(main())
"""

RIG = """
import asyncio, sys, time
sys.path.insert(0, {tests!r}); sys.path.insert(0, {root!r})
from gridcourier.runtime.motion.clock import MonotonicClock
from gridcourier.runtime.config import PinConfig
from gridcourier.runtime.hardware.sim import SimRobot
backend = {backend!r}
P = PinConfig()
if backend == "lgpio":
    from fake_rgpiod import FakeRgpiod
    daemon = FakeRgpiod()
else:
    from fake_pigpiod import FakePigpiod
    daemon = FakePigpiod()
print(daemon.port, flush=True)

def side(en, a, b):
    if backend == "lgpio":
        level = daemon.duty_of(en)
    else:
        pwm = daemon.pin(en).hw_pwm
        level = pwm[1] / 1e6 if pwm else 0.0
    hi_a, hi_b = daemon.pin(a).level, daemon.pin(b).level
    return level if hi_a and not hi_b else -level if hi_b and not hi_a else 0.0

async def bridge():
    clock = MonotonicClock()
    sim = SimRobot(clock, seed=3)
    t0 = clock.now()
    sent = [0, 0]
    while True:
        await asyncio.sleep(0.002)
        if backend == "pigpio":
            daemon.tick = (1_000_000 + int((clock.now() - t0) * 1e6)) % (1 << 32)
        sim.set_duty(side(P.ena, P.in1, P.in2), side(P.enb, P.in3, P.in4))
        r = sim.read_encoders()
        for i, (count, gpio) in enumerate(((r.left_ticks, P.encoder_left), (r.right_ticks, P.encoder_right))):
            while sent[i] < count:
                if backend == "lgpio":
                    daemon.edge(gpio, time.monotonic_ns())
                else:
                    daemon.edge(gpio, tick=daemon.tick)
                sent[i] += 1
asyncio.run(bridge())
"""


def cpu_s(pid: int) -> float:
    """CPU seconds of process ``pid`` so far, all its threads: the scheduler's own count (ns)
    where the kernel keeps one, else user + system time (in clock ticks, 10 ms)."""
    try:
        return sum(int(Path(task, "schedstat").read_text().split()[0])
                   for task in Path(f"/proc/{pid}/task").iterdir()) / 1e9
    except (OSError, ValueError, IndexError):
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / TICK_S


def serpentine(rows: int = 10, cols: int = 12) -> list[str]:
    """A long back-and-forth plan on an open course (so the robot keeps driving)."""
    moves: list[str] = []
    for r in range(rows):
        moves += ["2" if r % 2 == 0 else "0"] * (cols - 1)
        if r < rows - 1:
            moves.append("3")
    return moves


def measure(backend: str, seconds: float, folder: Path, windows: int = 5,
            telemetry_hz: float = 10.0, profile: str | None = None) -> dict[str, Any]:
    """Median CPU shares over ``windows`` windows of one drive (the runtime's and the bare loop's)."""
    rig = subprocess.Popen([sys.executable, "-c", RIG.format(tests=str(ROOT / "tests"), root=str(ROOT),
                                                             backend=backend)],
                           stdout=subprocess.PIPE, text=True)
    assert rig.stdout is not None
    port = int(rig.stdout.readline())
    with mosquitto(folder) as broker:
        conf = folder / f"{backend}.toml"
        key = "pigpio_port" if backend == "pigpio" else 'rgpiod_host = "127.0.0.1"\nrgpiod_port'
        conf.write_text(f'backend = "{backend}"\nrobot_id = "cpu-{backend}"\ntelemetry_hz = {telemetry_hz}\n'
                        f"{key} = {port}\n[drive]\nstall_s = 30\n")
        robot = subprocess.Popen([EXE, "runtime", "--config", str(conf), "--mqtt", f"mqtt://127.0.0.1:{broker}"],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        bare = subprocess.Popen([sys.executable, "-c", BARE_LOOP])
        helpers: list[subprocess.Popen[str]] = []
        try:
            subprocess.run(["mosquitto_sub", "-h", "127.0.0.1", "-p", str(broker), "-t",
                            f"gridcourier/cpu-{backend}/availability", "-C", "1", "-W", "20"],
                           capture_output=True, check=True)
            plan = json.dumps({"array": serpentine()})
            subprocess.run(["mosquitto_pub", "-h", "127.0.0.1", "-p", str(broker), "-q", "1", "-r", "-t",
                            f"gridcourier/cpu-{backend}/plan", "-m", plan], check=True)
            telemetry = subprocess.Popen(["mosquitto_sub", "-h", "127.0.0.1", "-p", str(broker), "-t",
                                          f"gridcourier/cpu-{backend}/telemetry"], stdout=subprocess.PIPE,
                                         text=True)
            helpers.append(telemetry)
            time.sleep(3.0)  # warm up: the first moves, imports settled (a window, not a signal)
            spy = None if profile is None else subprocess.Popen(
                [str(Path(sys.executable).parent / "py-spy"), "record", "-p", str(robot.pid), "-d",
                 str(int(seconds)), "-r", "200", "-t", "-f",
                 "speedscope" if profile.endswith(".json") else "flamegraph", "-o", profile],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            shares: list[tuple[float, float]] = []
            for _ in range(windows):
                start = (time.monotonic(), cpu_s(robot.pid), cpu_s(bare.pid))
                time.sleep(seconds / windows)
                end = (time.monotonic(), cpu_s(robot.pid), cpu_s(bare.pid))
                wall = end[0] - start[0]
                shares.append(((end[1] - start[1]) / wall, (end[2] - start[2]) / wall))
            telemetry.terminate()
            out, _ = telemetry.communicate(timeout=5)
            if spy is not None:
                spy.wait(timeout=30)
            states = [json.loads(line).get("state") for line in out.splitlines() if line.startswith("{")]
        finally:
            for proc in (robot, bare, *helpers):
                proc.terminate()
                proc.wait(timeout=15)
            rig.kill()
    return {"wall_s": seconds, "runtime": statistics.median(r for r, _ in shares),
            "bare": statistics.median(b for _, b in shares), "runtime_max": max(r for r, _ in shares),
            "driving_share": states.count("driving") / max(1, len(states)), "telemetry": len(states),
            "states": sorted(set(map(str, states)))}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--backend", choices=("lgpio", "pigpio", "both"), default="both")
    parser.add_argument("--profile", metavar="FILE", help="also sample the runtime with py-spy over the "
                        "windows (FILE.svg: a flame graph, FILE.json: speedscope); it adds its own load")
    args = parser.parse_args()
    print(f"machine: {machine()}")
    backends = ["lgpio", "pigpio"] if args.backend == "both" else [args.backend]
    print("\nmedians of 5 windows")
    print("backend   window   runtime CPU (share of a core)   bare 50 Hz loop   ratio   driving   "
          "telemetry")
    with tempfile.TemporaryDirectory() as tmp:
        for backend in backends:
            (Path(tmp) / backend).mkdir()
            profile = None if args.profile is None else args.profile.replace(".", f"-{backend}.", 1)
            r = measure(backend, args.seconds, Path(tmp) / backend, profile=profile)
            verdict = "met" if r["runtime"] < 0.02 else "NOT met"
            print(f"{backend:<8}  {r['wall_s']:5.1f}s   {r['runtime'] * 100:6.2f}% ({verdict:<7})"
                  f"               {r['bare'] * 100:6.2f}%        {r['runtime'] / max(r['bare'], 1e-9):5.1f}x"
                  f"   {r['driving_share'] * 100:5.0f}%   {r['telemetry']:>5.0f} msgs")
            if r["driving_share"] < 0.9:
                raise SystemExit(f"{backend}: the robot was not driving through the window (states "
                                 f"{r['states']}): the figure would be an idle robot's")
    return 0


if __name__ == "__main__":
    sys.exit(main())
