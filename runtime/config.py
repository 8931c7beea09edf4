"""Configuration of the robot: drive calibration and gains (validated, frozen, units in names)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

from gridcourier.errors import ConfigError, CourseError, PlanError
from gridcourier.grid import MAX_COURSE_BYTES, Course
from gridcourier.mqtt_url import Brokers
from gridcourier.protocol import check_robot_id
from gridcourier.protocol.vda5050 import parse_identity
from gridcourier.untrusted import load_json_file, load_toml_file


@dataclass(frozen=True, kw_only=True)
class DriveConfig:
    """Calibration and gains of the encoder-PID drive.

    The defaults are calibrated for the simulated robot (:class:`runtime.hardware.sim.SimParams`); a real
    robot is calibrated as the README describes and sets them in its TOML file.
    """

    loop_hz: float = 50.0
    """Rate of the encoder-PID loop."""
    cell_m: float = 0.30
    """The side of the cell ``ticks_per_cell`` was calibrated for, metres: a course of another cell
    size is refused (the robot would drive each move that much too far or too short)."""
    ticks_per_cell: float = 58.76
    """Encoder ticks of one wheel for one cell forward."""
    ticks_per_turn: float = 32.0
    """Ticks of each wheel for a 90-degree spin in place (a pivot's outer wheel needs twice)."""
    turn_mode: str = "spin"
    """``spin`` (in place, the sides turn opposite ways) or ``pivot`` (the paper's: one side
    drives, the other halts)."""
    max_speed_m_s: float = 0.45
    """Top speed on a straight, metres per second: consecutive moves in one direction are one
    motion, which accelerates to this, passes the cell centres and brakes for the last one."""
    turn_speed_m_s: float = 0.20
    """Top wheel speed while turning, metres per second of wheel travel."""
    accel_m_s2: float = 0.5
    """Acceleration and braking limit, metres per second squared (straights and turns)."""
    creep_m_s: float = 0.06
    """The least speed a move is driven at until its target (braking ends here, above the
    motors' deadband, so the last ticks come)."""
    speed_kp: float = 0.004
    """Speed PID proportional gain, duty per tick/s."""
    speed_ki: float = 0.03
    """Speed PID integral gain, duty per tick."""
    speed_kd: float = 0.0
    """Speed PID derivative gain, duty per tick/s^2."""
    straight_gain: float = 4.0
    """Straightness correction, tick/s of wheel speed per tick of heading error."""
    deadband: float = 0.12
    """Duty below which the motors do not turn (feedforward offset)."""
    full_duty_ticks_s: float = 120.0
    """Wheel speed at full duty, ticks per second (feedforward slope)."""
    deadband_right: float | None = None
    """The right side's deadband, where it differs from the left's (``deadband``); None: the same."""
    full_duty_ticks_s_right: float | None = None
    """The right side's speed at full duty, where it differs; None: ``full_duty_ticks_s``."""
    stall_s: float = 0.5
    """Duty applied with no ticks for this long is a stall: motors stop and a fault is raised."""
    stop_lead_ticks: float = 1.0
    """Cut the duty this many ticks before the target: the wheels coast on, and between edges
    they are already up to a tick further than counted."""
    settle_s: float = 0.1
    """Wait after a move's ticks are reached, so the coast is counted in that move."""

    def faster(self, factor: float) -> DriveConfig:
        """This drive with cruise and turn speeds scaled by ``factor`` (0.1-3), for a brisk simulator."""
        if isinstance(factor, bool) or not isinstance(factor, (int, float)) or not 0.1 <= factor <= 3.0:
            raise ConfigError(f"speed factor must be between 0.1 and 3, got {factor!r:.40}")
        return replace(self, max_speed_m_s=self.max_speed_m_s * factor,
                       turn_speed_m_s=self.turn_speed_m_s * factor, accel_m_s2=self.accel_m_s2 * factor,
                       creep_m_s=self.creep_m_s * min(factor, 1.0))

    def for_cell(self, cell_m: float) -> DriveConfig:
        """This drive calibrated for cells of ``cell_m`` metres, where the wheels' ticks per metre
        is known (the simulator's own geometry; a real robot is measured with ``calibrate``)."""
        if abs(cell_m - self.cell_m) <= 1e-9 * self.cell_m:
            return self
        return replace(self, cell_m=cell_m, ticks_per_cell=self.ticks_per_cell * cell_m / self.cell_m)

    @property
    def ticks_per_m(self) -> float:
        """Encoder ticks of one wheel per metre of travel."""
        return self.ticks_per_cell / self.cell_m

    def check_course(self, course_cell_m: float | None, what: str = "the course") -> None:
        """ConfigError unless a course of ``course_cell_m`` metre cells (None: not stated) fits
        this calibration."""
        if course_cell_m is not None and abs(course_cell_m - self.cell_m) > 1e-6 * self.cell_m:
            raise ConfigError(f"{what} has {course_cell_m:g} m cells but the robot is calibrated for "
                              f"{self.cell_m:g} m cells ([drive] cell_m): recalibrate ticks_per_cell for "
                              f"{course_cell_m:g} m and set cell_m, or use a course made at "
                              f"{self.cell_m:g} m")

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "turn_mode":
                if value not in ("pivot", "spin"):
                    raise ConfigError(f"turn_mode must be 'pivot' or 'spin', got {value!r}")
                continue
            if value is None and f.name in ("deadband_right", "full_duty_ticks_s_right"):
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"{f.name} must be a number, got {value!r}")
            may_be_zero = ("speed_ki", "speed_kd", "deadband", "deadband_right")
            if value < 0 or (value == 0 and f.name not in may_be_zero):
                raise ConfigError(f"{f.name} must be positive, got {value!r}")
        if not 1 <= self.loop_hz <= 1000:
            raise ConfigError(f"loop_hz must be between 1 and 1000, got {self.loop_hz}")
        for name in ("deadband", "deadband_right"):
            value = getattr(self, name)
            if value is not None and not 0 <= value < 1:
                raise ConfigError(f"{name} must be from 0 to below 1, got {value}")
        if not 0.02 <= self.cell_m <= 5.0:
            raise ConfigError(f"cell_m must be between 0.02 and 5 metres, got {self.cell_m}")
        if self.creep_m_s > min(self.max_speed_m_s, self.turn_speed_m_s):
            raise ConfigError(f"creep_m_s must be at most max_speed_m_s and turn_speed_m_s, "
                              f"got {self.creep_m_s}")

    @property
    def track_ticks(self) -> float:
        """Effective track width in ticks of wheel travel (from the turn calibration)."""
        return self.ticks_per_turn * 4 / math.pi

    def deadband_of(self, side: int) -> float:
        """The deadband of side 0 (left) or 1 (right)."""
        return self.deadband_right if side == 1 and self.deadband_right is not None else self.deadband

    def full_duty_of(self, side: int) -> float:
        """The speed at full duty of side 0 (left) or 1 (right), ticks per second."""
        if side == 1 and self.full_duty_ticks_s_right is not None:
            return self.full_duty_ticks_s_right
        return self.full_duty_ticks_s

    def feedforward(self, speed_ticks_s: float, side: int = 0) -> float:
        """The duty expected to give ``speed_ticks_s`` on ``side`` (0 for 0)."""
        if speed_ticks_s <= 0:
            return 0.0
        band = self.deadband_of(side)
        return min(1.0, band + speed_ticks_s / self.full_duty_of(side) * (1 - band))



def _check_gpio(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 27:
        raise ConfigError(f"{name} must be a BCM GPIO number 0-27, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class PinConfig:
    """Wiring of the L298N and the encoders (BCM GPIO numbers) and the PWM settings."""

    ena: int = 12
    """L298N ENA (left side PWM); GPIO12 is hardware PWM0."""
    enb: int = 13
    """L298N ENB (right side PWM); GPIO13 is hardware PWM1."""
    in1: int = 5
    """L298N IN1 (left forward)."""
    in2: int = 6
    """L298N IN2 (left reverse)."""
    in3: int = 16
    """L298N IN3 (right forward)."""
    in4: int = 20
    """L298N IN4 (right reverse)."""
    encoder_left: int = 17
    """Left encoder output."""
    encoder_right: int = 27
    """Right encoder output."""
    hardware_pwm: bool = True
    """Use the hardware PWM peripheral (ENA/ENB must be GPIO12/13/18/19); else pigpio's DMA PWM."""
    pwm_hz: int = 1000
    """PWM frequency."""
    pwm_range: int = 1000
    """Software PWM range (steps of duty), when hardware_pwm is off."""
    glitch_filter_us: int = 100
    """Encoder edges must hold this long to count (removes contact bounce)."""
    estop: int | None = None
    """GPIO of a normally-closed e-stop button to ground, with the pull-up on: pressed, or a cut
    wire, reads high and latches the e-stop within one control period, whatever the network is
    doing; ``resume`` is refused while it reads pressed. None: no button."""
    estop_filter_us: int = 5_000
    """The button's level must hold this long to count (contact bounce, electrical noise)."""

    def __post_init__(self) -> None:
        names: tuple[str, ...] = ("ena", "enb", "in1", "in2", "in3", "in4", "encoder_left", "encoder_right")
        if self.estop is not None:
            names = (*names, "estop")
        for name in names:
            _check_gpio(name, getattr(self, name))
        if not 0 <= self.estop_filter_us <= 300_000:
            raise ConfigError(f"estop_filter_us must be between 0 and 300000, got {self.estop_filter_us}")
        values = [getattr(self, n) for n in names]
        for name in names:
            if values.count(getattr(self, name)) > 1:
                raise ConfigError(f"{name} shares GPIO {getattr(self, name)} with another pin")
        if self.hardware_pwm:
            for name in ("ena", "enb"):
                if getattr(self, name) not in (12, 13, 18, 19):
                    raise ConfigError(f"{name} GPIO {getattr(self, name)} has no hardware PWM "
                                      "(use 12, 13, 18 or 19, or set hardware_pwm = false)")
        if not 1 <= self.pwm_hz <= 100_000:
            raise ConfigError(f"pwm_hz must be between 1 and 100000, got {self.pwm_hz}")
        if not 25 <= self.pwm_range <= 40_000:
            raise ConfigError(f"pwm_range must be between 25 and 40000, got {self.pwm_range}")
        if not 0 <= self.glitch_filter_us <= 300_000:
            raise ConfigError(f"glitch_filter_us must be between 0 and 300000, got {self.glitch_filter_us}")



#: The optional sensors (``drive --sensors``; the encoders are always used).
SENSORS = ("gyro", "lines", "range")
#: The range sensors, in the order of :attr:`SensorConfig.range_mounts` and their readings.
RANGE_NAMES = ("front", "left", "right")


@dataclass(frozen=True, kw_only=True)
class SensorConfig:
    """The ``[sensors]`` table: which optional sensors the robot has, where and how they sit.

    Wiring (the defaults)::

        MPU-6050   VCC 3V3  GND  SDA <- GPIO2 (pin 3)  SCL <- GPIO3 (pin 5)  bus 1, address 0x68
        line left  DO -> GPIO23 (pin 16)     line right  DO -> GPIO24 (pin 18)   (3V3 modules)
        TF-Luna x3 5V  GND  SDA/SCL on bus 1 beside the gyro, pin 5 to GND (I2C mode)
                   front 0x11, left 0x12, right 0x13
    """

    gyro: bool = False
    """An MPU-6050-class gyro on I2C gives the heading (read through the GPIO daemon)."""
    lines: bool = False
    """Two grid-line sensors give position fixes at the cell boundaries' tape."""
    range: bool = False
    """Three time-of-flight range sensors (front, left, right): the front one stops the robot
    before it touches what is in its way, all three localise it on its floor plan. On a Pi: three
    Benewake TF-Luna on I2C (:mod:`runtime.hardware.tfluna`)."""
    range_bus: int = 1
    """The I2C bus of the range sensors (1: the header's SDA/SCL, shared with the gyro)."""
    range_addresses: tuple[int, int, int] = (0x11, 0x12, 0x13)
    """The I2C addresses of the front, left and right range sensors (a TF-Luna comes at 0x10: give
    each its own, one at a time on the bus, with ``gridcourier range-address --to ADDR``)."""
    range_ahead_m: float = 0.13
    """How far ahead of the robot's centre the front sensor sits (at the body's front), metres."""
    range_side_m: float = 0.08
    """How far to each side of the centre the side sensors sit, metres."""
    range_side_yaw_deg: float = 45.0
    """How far from straight ahead each side sensor looks, degrees: 45, so that they see who is
    about to cross the robot's way (the robot slows for them) and still find the walls to
    localise by; 90 looks square to the sides."""
    range_max_m: float = 2.5
    """Beyond this the sensors see nothing, metres."""
    range_cone_deg: float = 6.0
    """Half-width of each range sensor's field of view, degrees (a VL53L1X with its region of
    interest narrowed): a reading is the nearest surface anywhere in it, and the localiser
    places it so (a door's jamb seen at the cone's edge is not a wall ahead)."""
    stop_gap_m: float = 0.07
    """The robot stops this far short of what the front sensor sees, metres."""
    stale_s: float = 0.25
    """A front distance older than this is no distance: the robot stops until one comes."""
    stuck_s: float = 10.0
    """Held up this long by something in its way, the robot reports that it is stuck (it still
    goes on once the way clears)."""
    gyro_bus: int = 1
    """The I2C bus of the gyro (1: the header's SDA/SCL)."""
    gyro_address: int = 0x68
    """The gyro's I2C address (0x68, or 0x69 with AD0 high)."""
    gyro_z_up: bool = True
    """The chip lies flat, its z axis up (counter-clockwise seen from above reads positive)."""
    gyro_scale: float = 1.0
    """Correction of the gyro's sensitivity where it has been measured (the datasheet allows 3%;
    ten spins against a mark give it to 0.05%); with line sensors the robot learns the rest."""
    line_left: int = 23
    """GPIO of the left line sensor's output."""
    line_right: int = 24
    """GPIO of the right line sensor's output."""
    line_level: int = 1
    """The output's level over the tape (most comparator modules: 1 over black tape)."""
    line_filter_us: int = 300
    """A line sensor's level must hold this long to count."""
    cell_m: float | None = None
    """Cell side of the taped grid, metres; None: the drive's (``[drive] cell_m``), which it must
    equal where it is set."""
    line_ahead_m: float = 0.07
    """How far ahead of the axle the line sensors are, metres."""
    line_spacing_m: float = 0.14
    """Distance between the two line sensors, metres."""
    line_width_m: float = 0.019
    """Width of the tape, metres."""
    line_latency_s: float = 0.001
    """How late the sensors' output follows the line, seconds."""

    @classmethod
    def of(cls, names: str) -> SensorConfig:
        """The sensors of a ``--sensors`` list: ``gyro,lines``, a subset, or ``none``."""
        words = [w.strip() for w in names.split(",")] if names.strip() else []
        if words == ["none"]:
            return cls()
        bad = [w for w in words if w not in SENSORS]
        if bad or not words or len(set(words)) != len(words):
            raise ConfigError("sensors must be a comma-separated subset of gyro,lines,range, or none; "
                              f"got {names!r:.60}")
        return cls(gyro="gyro" in words, lines="lines" in words, range="range" in words)

    @property
    def range_mounts(self) -> tuple[tuple[float, float, float], ...]:
        """Where the range sensors sit: ``(ahead, left, yaw)`` of the front, left and right ones,
        metres and radians from the robot's centre and heading (yaw to the left positive)."""
        side, yaw = self.range_side_m, math.radians(self.range_side_yaw_deg)
        return ((self.range_ahead_m, 0.0, 0.0), (0.0, side, yaw), (0.0, -side, -yaw))

    @property
    def names(self) -> list[str]:
        """The optional sensors in use, for reports (``[]``: encoders only)."""
        return [n for n in SENSORS if getattr(self, n)]

    def __post_init__(self) -> None:
        for name in ("gyro", "lines", "range", "gyro_z_up"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"[sensors] {name} must be true or false, got {getattr(self, name)!r:.40}")
        for name in ("line_left", "line_right"):
            _check_gpio(f"[sensors] {name}", getattr(self, name))
        if self.line_left == self.line_right:
            raise ConfigError(f"[sensors] line_left and line_right share GPIO {self.line_left}")
        for name, low, high in (("gyro_bus", 0, 31), ("gyro_address", 0x08, 0x77), ("line_level", 0, 1),
                                ("line_filter_us", 0, 300_000), ("range_bus", 0, 31)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
                raise ConfigError(f"[sensors] {name} must be an integer {low}-{high}, got {value!r:.40}")
        self._check_range_addresses()
        ranges: tuple[tuple[str, float, float], ...] = (
            ("gyro_scale", 0.8, 1.2), ("line_ahead_m", 0.0, 1.0), ("range_ahead_m", 0.0, 1.0),
            ("range_side_m", 0.0, 1.0), ("range_side_yaw_deg", 20.0, 135.0), ("range_max_m", 0.1, 10.0),
            ("range_cone_deg", 0.0, 15.0),
            ("stop_gap_m", 0.02, 1.0),
            ("stale_s", 0.02, 2.0), ("stuck_s", 0.5, 3600.0),
            ("line_spacing_m", 0.005, 1.0), ("line_width_m", 0.001, 0.2), ("line_latency_s", 0.0, 0.05))
        for name, least, most in ranges:
            value = getattr(self, name)
            if (isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value)
                    or not least <= value <= most):
                raise ConfigError(f"[sensors] {name} must be between {least} and {most}, got {value!r:.40}")
        if self.cell_m is not None:
            value = self.cell_m
            if (isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value)
                    or not 0.02 <= value <= 5.0):
                raise ConfigError(f"[sensors] cell_m must be between 0.02 and 5, got {value!r:.40}")

    def _check_range_addresses(self) -> None:
        addresses = self.range_addresses
        if (not isinstance(addresses, (list, tuple)) or len(addresses) != 3
                or not all(isinstance(a, int) and not isinstance(a, bool) and 0x08 <= a <= 0x77
                           for a in addresses)):
            raise ConfigError("[sensors] range_addresses must be three I2C addresses 0x08-0x77 (front, "
                              f"left, right), got {addresses!r:.60}")
        object.__setattr__(self, "range_addresses", tuple(addresses))
        if len(set(addresses)) != 3:
            raise ConfigError(f"[sensors] range_addresses must differ, got {[hex(a) for a in addresses]}")
        if self.range and self.gyro and self.range_bus == self.gyro_bus and self.gyro_address in addresses:
            raise ConfigError(f"[sensors] a range sensor and the gyro share address {self.gyro_address:#04x} "
                              f"on I2C bus {self.gyro_bus}")

    def check_drive(self, drive: DriveConfig) -> None:
        """ConfigError unless these sensors fit ``drive``'s cells: one cell size, and line sensors
        close enough to the axle not to cross a line while turning."""
        if self.cell_m is not None and abs(self.cell_m - drive.cell_m) > 1e-6 * drive.cell_m:
            raise ConfigError(f"[sensors] cell_m {self.cell_m:g} differs from [drive] cell_m "
                              f"{drive.cell_m:g}")
        reach = math.hypot(self.line_ahead_m, self.line_spacing_m / 2)
        if self.lines and reach >= drive.cell_m / 2:
            raise ConfigError(f"[sensors] the line sensors sit {reach:.3f} m from the axle: more than half a "
                              f"cell ({drive.cell_m / 2:.3f} m), so they would cross lines while turning")


#: The GPIO backends a robot can run on.
BACKENDS = ("sim", "pigpio", "lgpio", "auto")


@dataclass(frozen=True, kw_only=True)
class RuntimeConfig:
    """Everything the robot service needs, from a TOML file and command-line overrides."""

    robot_id: str = "courier-1"
    """This robot's id: its MQTT topics are ``gridcourier/<robot_id>/...``."""
    backend: str = "sim"
    """``sim`` (the simulated robot), ``pigpio`` (a Pi 3/4 with pigpiod), ``lgpio`` (a Pi 5 or
    current Raspberry Pi OS: lg, locally or through rgpiod) or ``auto`` (:mod:`runtime.hardware.backends`)."""
    mqtt_url: str | None = None
    """Broker, ``mqtt://[user:password@]host[:port]`` or ``mqtts://...``; None: no MQTT."""
    mqtt_ca_file: str | None = None
    """CA certificate (PEM) that signed the broker's certificate, for ``mqtts://`` with a private
    CA; None uses the system's CAs."""
    plan_key_file: str | None = None
    """File holding the plan-signing key; with it only correctly signed plans are accepted."""
    mqtt_password_file: str | None = None
    """File holding the broker password for the user in ``mqtt_url`` (owner-only), so the
    password stays out of the TOML; under systemd, ``%d/mqtt.password`` with ``LoadCredential=``."""
    state_file: str | None = None
    """Where the crash-safe state lives (last cell, heading, plan progress); None keeps none."""
    jsonblob_url: str | None = None
    """A jsonblob-style URL to poll for plans; None: no polling."""
    poll_interval_s: float = 2.0
    """Seconds between polls of ``jsonblob_url``."""
    telemetry_hz: float = 10.0
    """Telemetry messages per second."""
    state_interval_s: float = 30.0
    """Seconds between retained state messages while nothing changes (a heartbeat); a change is
    published at once (within 0.1 s)."""
    command_link_timeout_s: float = 10.0
    """With a broker: once the commands' connection has been down this long, a moving robot stops
    (no e-stop could reach it) and new plans are refused until it is back; 0 never stops."""
    course: Course | None = None
    """The robot's own course (``course_file`` in TOML, ``--course``): every plan must stay inside
    it and off its obstacles, and a plan made for another course is rejected. None: the robot
    knows no map and believes a plan's own course."""
    start_cell: tuple[int, int] = (0, 0)
    """Where the robot stands when the service starts, ``[row, col]``."""
    start_heading: int = 2
    """The robot's heading at start: 0 LEFT, 1 UP, 2 RIGHT, 3 DOWN."""
    pigpio_host: str = "127.0.0.1"
    """pigpiod's address."""
    pigpio_port: int = 8888
    """pigpiod's port."""
    lgpio_chip: int = 0
    """The gpiochip of the 40-pin header, for lgpio: 0 on every Pi with a current kernel (a Pi 5
    on kernels before 6.6.45 called it 4)."""
    rgpiod_host: str | None = None
    """For lgpio: drive through the rgpiod daemon at this address; None uses the lgpio library in
    this process (the usual way on the Pi itself)."""
    rgpiod_port: int = 8889
    """rgpiod's port."""
    drive: DriveConfig = DriveConfig()
    """The ``[drive]`` table: calibration and gains."""
    pins: PinConfig = PinConfig()
    """The ``[pins]`` table: wiring."""
    sensors: SensorConfig = SensorConfig()
    """The ``[sensors]`` table: the optional gyro and line sensors."""
    vda5050: str | None = None
    """``MANUFACTURER/SERIAL``: also speak VDA 5050 v2.1 on ``uagv/v2/<manufacturer>/<serial>/...``
    (beside our own topics); needs ``mqtt_url`` and the robot's own course (its map)."""
    vda5050_visualization_hz: float = 1.0
    """VDA 5050 ``visualization`` messages per second; 0 sends none."""

    @property
    def vda5050_identity(self) -> tuple[str, str]:
        """``(manufacturer, serial)`` of ``vda5050``."""
        if self.vda5050 is None:
            raise ConfigError("vda5050 is not set")
        return parse_identity(self.vda5050)

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ConfigError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        try:
            check_robot_id(self.robot_id)
        except PlanError as exc:
            raise ConfigError(f"robot_id: {exc}") from None
        for name in ("mqtt_ca_file", "plan_key_file", "mqtt_password_file", "state_file"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or not value):
                raise ConfigError(f"{name} must be a file path, got {value!r:.60}")
        for name in ("mqtt_url", "jsonblob_url"):
            value = getattr(self, name)
            if value is None:
                continue
            schemes = ("mqtt://", "mqtts://") if name == "mqtt_url" else ("http://", "https://")
            if not isinstance(value, str) or not value.startswith(schemes):
                raise ConfigError(f"{name} must start with {' or '.join(schemes)}, got {value!r}")
            if name == "mqtt_url":
                Brokers.parse(value)  # each URL of a list of brokers (a cluster's nodes)
        for name, low, high in (("poll_interval_s", 0.1, 3600), ("telemetry_hz", 0.1, 50),
                                ("state_interval_s", 0.1, 3600), ("command_link_timeout_s", 0, 3600)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
                raise ConfigError(f"{name} must be between {low} and {high}, got {value!r}")
        self._check_vda5050()
        cell = self.start_cell
        if (not isinstance(cell, (list, tuple)) or len(cell) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in cell)):
            raise ConfigError(f"start_cell must be a [row, col] pair of non-negative integers, got {cell!r}")
        object.__setattr__(self, "start_cell", (cell[0], cell[1]))
        self.sensors.check_drive(self.drive)
        if self.sensors.range and self.course is None:
            raise ConfigError("[sensors] range needs the robot's own course (course_file, --course): "
                              "its walls are what the sensors see and the map it localises on")
        if self.course is not None:
            self.drive.check_course(self.course.frame.cell_m if self.course.frame else None)
        if self.course is not None and not self.course.is_free(self.start_cell):
            raise ConfigError(f"start_cell {list(self.start_cell)} is not a free cell of the course")
        if self.start_heading not in (0, 1, 2, 3):
            raise ConfigError(f"start_heading must be 0-3, got {self.start_heading!r}")
        for name in ("pigpio_port", "rgpiod_port"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 65535:
                raise ConfigError(f"{name} must be 1-65535, got {value!r}")
        chip = self.lgpio_chip
        if isinstance(chip, bool) or not isinstance(chip, int) or not 0 <= chip <= 15:
            raise ConfigError(f"lgpio_chip must be 0-15, got {self.lgpio_chip!r}")
        if self.rgpiod_host is not None and (not isinstance(self.rgpiod_host, str) or not self.rgpiod_host):
            raise ConfigError(f"rgpiod_host must be a host name, got {self.rgpiod_host!r:.60}")
        if self.sensors.lines:
            p = self.pins
            taken = {getattr(p, n): n for n in ("ena", "enb", "in1", "in2", "in3", "in4", "encoder_left",
                                                "encoder_right", "estop") if getattr(p, n) is not None}
            if self.sensors.gyro:
                taken |= {2: "I2C SDA", 3: "I2C SCL"}
            for name in ("line_left", "line_right"):
                gpio = getattr(self.sensors, name)
                if gpio in taken:
                    raise ConfigError(f"[sensors] {name} shares GPIO {gpio} with {taken[gpio]}")


    def _check_vda5050(self) -> None:
        hz = self.vda5050_visualization_hz
        if isinstance(hz, bool) or not isinstance(hz, (int, float)) or not 0 <= hz <= 50:
            raise ConfigError(f"vda5050_visualization_hz must be between 0 and 50, got {hz!r}")
        if self.vda5050 is None:
            return
        try:
            parse_identity(self.vda5050)
        except PlanError as exc:
            raise ConfigError(str(exc)) from None
        if self.mqtt_url is None:
            raise ConfigError("vda5050 needs a broker (mqtt_url, --mqtt)")
        if self.course is None:
            raise ConfigError("vda5050 needs the robot's own course (course_file, --course): an order's "
                              "nodes are points on its map")


def load_runtime_config(path: str | None, **overrides: Any) -> RuntimeConfig:
    """Read a TOML file (or nothing) and apply overrides that are not None."""
    data: dict[str, Any] = {}
    if path is not None:
        data = load_toml_file(path, "config", error=ConfigError)
    if "course" in data:
        raise ConfigError("config key 'course' is not allowed: name the course's file with course_file")
    in_file = data.pop("course_file", None)
    course_file = overrides.pop("course_file", None) or in_file
    if course_file is not None:
        if not isinstance(course_file, str):
            raise ConfigError(f"course_file must be a path, got {course_file!r:.60}")
        data["course"] = load_course_json(course_file)
        data.setdefault("start_cell", data["course"].source)
    known = {f.name for f in fields(RuntimeConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"config has unknown key {unknown[0]!r}")
    raw_drive = data.get("drive")
    for table, cls in (("drive", DriveConfig), ("pins", PinConfig), ("sensors", SensorConfig)):
        if table in data:
            data[table] = _from_table(cls, data[table], table)
    if isinstance(data.get("start_heading"), str):
        names = {"left": 0, "up": 1, "right": 2, "down": 3}
        heading = data["start_heading"].lower()
        if heading not in names:
            raise ConfigError(f"start_heading must be 0-3 or left/up/right/down, got {heading!r}")
        data["start_heading"] = names[heading]
    data.update({k: v for k, v in overrides.items() if v is not None})
    course = data.get("course")
    stated = isinstance(raw_drive, dict) and ("cell_m" in raw_drive or "ticks_per_cell" in raw_drive)
    if data.get("backend", "sim") == "sim" and isinstance(course, Course) and course.frame and not stated:
        # the simulated robot's wheels are known exactly: it is calibrated for the course's cells
        data["drive"] = data.get("drive", DriveConfig()).for_cell(course.frame.cell_m)
    try:
        return RuntimeConfig(**data)
    except TypeError as exc:
        raise ConfigError(f"config: {exc}") from exc


#: ``[drive]`` keys of earlier releases, in ticks, and what took their place (in metres).
RENAMED_DRIVE_KEYS = {"cruise_ticks_s": "max_speed_m_s", "turn_ticks_s": "turn_speed_m_s",
                      "ramp_ticks": "accel_m_s2", "min_speed_fraction": "creep_m_s"}


def _from_table(cls: type[Any], data: object, where: str) -> Any:
    """Build the config dataclass ``cls`` from a TOML table, naming unknown keys."""
    if not isinstance(data, dict):
        raise ConfigError(f"[{where}] must be a table")
    if cls is DriveConfig:
        for old, new in RENAMED_DRIVE_KEYS.items():
            if old in data:
                raise ConfigError(f"[drive] {old} is gone: speeds are in metres now, set {new} instead "
                                  f"(ticks/s / ticks_per_cell * cell_m is m/s)")
    unknown = sorted(set(data) - {f.name for f in fields(cls)})
    if unknown:
        raise ConfigError(f"[{where}] has unknown key {unknown[0]!r}")
    return cls(**data)


def load_course_json(path: str) -> Course:
    """Read the robot's course, a JSON file (the robot has no text-map reader: that lives in rl)."""
    # a building's course (a floor plan, thousands of obstacles) is larger than any plan
    data = load_json_file(path, "course", max_bytes=MAX_COURSE_BYTES, max_depth=4, error=CourseError)
    try:
        return Course.from_dict(data)
    except CourseError as exc:
        raise CourseError(f"{path}: {exc}") from None
