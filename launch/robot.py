"""The robot process's composition root: hardware, clock, state file, links and the service.

::

    config --> hardware (sim | pigpio | lgpio) --+
           --> state file (read once) ---+--> RobotService <-- plan, cmd --- MqttLink <--> broker
                                         |        |  publish(name, payload) --^
                                         |        +--> VdaVehicle <-- order, instantActions --- VdaLink
                                         +--------+--> BlobPoller (jsonblob URL) --> submit_document

The service builds no link and knows no transport: it gets ``publish`` and is fed messages.
``gridcourier runtime`` and the demo's simulated robots are both assembled here.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import signal
from collections.abc import Coroutine, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gridcourier.errors import GridcourierError
from gridcourier.grid import Direction
from gridcourier.mqtt import Backoff
from gridcourier.mqtt_url import Brokers
from gridcourier.runtime.config import RuntimeConfig, load_runtime_config
from gridcourier.runtime.hardware.backends import resolved
from gridcourier.runtime.hardware.hardware import Clock, Hardware
from gridcourier.runtime.jobs.state_store import SavedState, StateStore
from gridcourier.runtime.link.mqtt_link import MqttLink, client_id_for
from gridcourier.runtime.link.vda_link import VdaLink
from gridcourier.runtime.motion.drive import unwrap_group
from gridcourier.runtime.service import RobotService
from gridcourier.signing import read_secret

log = logging.getLogger(__name__)


@dataclass
class Robot:
    """A service with its links, ready to run: ``await robot.service.run(robot.tasks)``."""

    service: RobotService
    link: MqttLink | None = None
    """The MQTT link, when the config names a broker."""
    tasks: list[Coroutine[Any, Any, None]] = field(default_factory=list)
    """The links' loops, to run beside the service's own tasks."""
    vda_link: VdaLink | None = None
    """The VDA 5050 link, when the config names this robot's VDA 5050 identity."""


def assemble(config: RuntimeConfig, hardware: Hardware, clock: Clock, *, store: StateStore | None = None,
             saved: SavedState | None = None, backoff: Backoff | None = None) -> Robot:
    """Wire the service to the links ``config`` names (MQTT, a polled jsonblob URL)."""
    service: RobotService  # bound below; the link's handler looks it up only once messages flow
    link = None
    if config.mqtt_url:
        tls = Brokers.parse(config.mqtt_url).tls_context(config.mqtt_ca_file)

        async def on_message(name: str, payload: bytes, retained: bool) -> None:
            await service.on_mqtt(name, payload, retained)

        renamed = saved.robot_id if saved and saved.robot_id not in (None, config.robot_id) else None
        secret = config.mqtt_password_file
        password = read_secret(secret, "broker password") if secret else None
        link = MqttLink(config.mqtt_url, config.robot_id, on_message, tls_context=tls, backoff=backoff,
                        previous_id=renamed, password=password,
                        client_id=client_id_for(config.robot_id, config.state_file),
                        on_commands=lambda up: service.command_link(up),
                        on_connected=lambda: service.restate())
    world = getattr(hardware, "world", None)  # the simulated robot's walls: its map too
    walls = world.field() if world is not None and config.sensors.range else None
    service = RobotService(config, hardware, clock, publish=link.publish if link else None,
                           store=store, saved=saved, walls=walls)
    if link is not None:
        service.command_link(False)  # down until it first connects: the guard counts from now
    robot = Robot(service, link, [link.run()] if link else [])
    if service.vda is not None and link is not None and config.mqtt_url:
        robot.vda_link = VdaLink(config.mqtt_url, service.vda, client_id=f"{link.client_id}-vda",
                                 tls_context=link.tls_context, backoff=backoff, password=password)
        robot.tasks.append(robot.vda_link.run())
    if config.jsonblob_url:
        from gridcourier.runtime.link.blob_poller import BlobPoller

        async def submit(document: Any) -> None:
            service.submit_document(document, "jsonblob")

        robot.tasks.append(BlobPoller(config.jsonblob_url, config.poll_interval_s, submit).run())
    return robot


def build_hardware(config: RuntimeConfig, clock: Clock, saved: SavedState | None) -> Hardware:
    """The backend ``config`` names; the simulated robot stands where the last run left it."""
    if config.backend == "pigpio":
        from gridcourier.runtime.hardware.pigpio_backend import PigpioHardware

        return PigpioHardware(config.pins, clock, host=config.pigpio_host, port=config.pigpio_port,
                              sensors=config.sensors)
    if config.backend == "lgpio":
        from gridcourier.runtime.hardware.lgpio_backend import LgpioHardware

        return LgpioHardware(config.pins, clock, chip=config.lgpio_chip, host=config.rgpiod_host,
                             port=config.rgpiod_port, sensors=config.sensors)
    from gridcourier.runtime.hardware.sim import SimRobot, sim_params_for

    cell, heading = (saved.cell, saved.heading) if saved else (config.start_cell, config.start_heading)
    from gridcourier.runtime.hardware.sim_world import SimWorld

    params = sim_params_for(config.sensors, cell_m=config.drive.cell_m)
    # with range sensors it drives among its course's walls (their cells: the service knows no image)
    world = SimWorld.of_course(config.course) if config.sensors.range and config.course else None
    return SimRobot(clock, cell=cell, heading=Direction(heading), params=params, world=world,
                    sensors=config.sensors)


async def run_service(config: RuntimeConfig) -> None:
    """Build the hardware and links that ``config`` names and run the service until cancelled."""
    from gridcourier.runtime.motion.clock import MonotonicClock

    clock = MonotonicClock()
    config = resolved(config)  # auto: lgpio or pigpio, decided once, shown in the state
    store = StateStore(config.state_file) if config.state_file else None
    saved = store.load() if store is not None else None
    hardware = build_hardware(config, clock, saved)
    robot = None
    try:
        robot = assemble(config, hardware, clock, store=store, saved=saved)
        await robot.service.run(robot.tasks)
    finally:
        hardware.close()
        if robot is not None and robot.link is not None:
            await robot.link.goodbye()


#: Credentials systemd hands the service (``LoadCredential=``), and the setting each one fills.
CREDENTIALS = (("mqtt.password", "mqtt_password_file"), ("plan.key", "plan_key_file"))


def credential_files(environ: Mapping[str, str]) -> dict[str, str]:
    """The credentials in systemd's ``$CREDENTIALS_DIRECTORY`` (the drop-ins' ``LoadCredential=``),
    as the settings they fill: a drop-in then needs no ``ExecStart=`` of its own."""
    folder = environ.get("CREDENTIALS_DIRECTORY")
    if not folder:
        return {}
    return {setting: str(Path(folder) / name) for name, setting in CREDENTIALS
            if (Path(folder) / name).is_file()}


def cmd_runtime(args: argparse.Namespace) -> int:
    """``gridcourier runtime``: the robot service, until SIGTERM or SIGINT.

    Settings come from the command line, else systemd's credentials, else the TOML file.
    """
    given = {"plan_key_file": args.key_file, "mqtt_password_file": args.mqtt_password_file}
    from_systemd = {k: v for k, v in credential_files(os.environ).items() if given[k] is None}
    config = load_runtime_config(args.config, backend=args.backend, mqtt_url=args.mqtt,
                                 robot_id=args.robot, jsonblob_url=args.jsonblob, course_file=args.course,
                                 state_file=args.state_file, vda5050=args.vda5050, **(given | from_systemd))

    if config.mqtt_url and not config.state_file:
        log.warning("no state file: this robot takes no retained plan or job (it could not tell one it "
                    "drove before a restart from a new one); set state_file (--state-file)")

    async def serve() -> None:
        main_task = asyncio.current_task()
        if main_task is None:  # pragma: no cover - asyncio.run always runs a task
            raise RuntimeError("no current task")
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, main_task.cancel)
        await run_service(config)

    try:
        asyncio.run(serve())
    except asyncio.CancelledError:
        return 0
    except BaseExceptionGroup as group:
        failure = unwrap_group(group)
        if not isinstance(failure, GridcourierError):
            raise
        raise failure from None
    return 0


def cmd_motors_off(args: argparse.Namespace) -> int:
    """``gridcourier motors-off``: drive both enables and the four direction pins low and let go,
    on the backend and wiring the configuration names (systemd's ExecStopPost runs it)."""
    import json

    from gridcourier.runtime.motion.clock import MonotonicClock

    config = resolved(load_runtime_config(args.config, backend=args.backend))

    async def zero() -> None:
        hardware = build_hardware(config, MonotonicClock(), None)
        try:
            hardware.stop()
        finally:
            hardware.close()

    asyncio.run(zero())
    pins = config.pins
    zeroed = [pins.ena, pins.enb, pins.in1, pins.in2, pins.in3, pins.in4]
    if args.json:
        print(json.dumps({"backend": config.backend, "zeroed": zeroed}))
    else:
        print(f"motors off ({config.backend}): GPIO {', '.join(map(str, zeroed))} low")
    return 0
