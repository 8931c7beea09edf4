"""The Raspberry Pi 5 (and current Raspberry Pi OS) backend: the L298N and the encoders through lg.

pigpio cannot drive a Pi 5 (its GPIO sit on the RP1 chip) and is gone from current Raspberry Pi
OS; lg is the library the Pi's own gpiozero uses there. It comes two ways, with one API, and this
module (the only one that imports either) takes both:

- ``lgpio``, the C library's Python binding, talking to ``/dev/gpiochipN`` in this process;
- ``rgpio``, the client of lg's daemon ``rgpiod``, when ``rgpiod_host`` is configured (a socket
  protocol; the tests exercise this client against an emulated daemon).

Wiring as for pigpio (:mod:`runtime.hardware.pigpio_backend`). The enables get lg's PWM (``tx_pwm``, duty in
percent), the direction pins are plain outputs, the encoders are claimed for alerts on both edges
with a debounce of ``glitch_filter_us`` (the equivalent of pigpio's glitch filter), the e-stop
input with its pull-up::

    alert (lg's thread): chip, gpio, level, timestamp (ns, 64-bit: no wraparound)
        --> a deque --> counted on the loop's thread at the next encoder read (every period),
            the time mapped onto the control clock

The timestamps come from the kernel's clock, not the control clock: the offset between the two
is the smallest ``read - stamped`` seen (an edge is never read before it happens), so an edge's
time is known to within the quickest hand-over.

Any lg failure (the daemon gone, a refused call) zeroes the motor pins if it still can and raises
:class:`runtime.hardware.hardware.HardwareError`.
"""

from __future__ import annotations

import atexit
import contextlib
import logging
import struct
from collections import deque
from collections.abc import Callable
from typing import Any

from gridcourier.runtime.config import PinConfig, SensorConfig
from gridcourier.runtime.hardware.hardware import Clock, EncoderReading, HardwareError, LineEdge, RangeReading
from gridcourier.runtime.hardware.i2c import I2cCalls
from gridcourier.runtime.hardware.mpu6050 import GYRO_ZOUT, open_gyro, rate_rad_s
from gridcourier.runtime.hardware.tfluna import TfLunaRanges, readdress

log = logging.getLogger(__name__)

#: How often a robot whose motors need no new command checks that rgpiod still answers, seconds.
ALIVE_EVERY_S = 0.1


def _library(remote: bool) -> Any:
    name = "rgpio" if remote else "lgpio"
    try:
        if remote:
            import rgpio

            return rgpio
        import lgpio

        return lgpio
    except ImportError as exc:
        raise HardwareError(f"the lgpio backend needs the {name} package (pip install {name}; on Raspberry "
                            f"Pi OS: sudo apt install python3-{name})") from exc


class LgpioHardware:
    """:class:`runtime.hardware.hardware.Hardware` through lg: the local library, or rgpiod when
    ``host`` is set."""

    def __init__(self, pins: PinConfig, clock: Clock, *, chip: int = 0, host: str | None = None,
                 port: int = 8889, sbc_factory: Callable[..., Any] | None = None,
                 sensors: SensorConfig | None = None) -> None:
        self.pins = pins
        self.sensors = sensors or SensorConfig()
        self._gyro = -1  # the gyro's I2C handle
        self._ranges: TfLunaRanges | None = None
        self._lines: deque[tuple[int, int, int]] = deque()
        """Line sensor edges from lg's thread, (sensor, level, timestamp ns), not yet read."""
        self.clock = clock
        self._chip = chip
        self._lg = _library(remote=host is not None)
        self._errors: tuple[type[BaseException], ...] = (self._lg.error, OSError, struct.error)
        self.where = f"rgpiod at {host}:{port}" if host is not None else f"/dev/gpiochip{chip}"
        if host is not None:
            factory = sbc_factory or self._lg.sbc
            self._api = factory(host, port, show_errors=False)
            if not self._api.connected:
                raise HardwareError(f"cannot connect to rgpiod at {host}:{port} (is it running? "
                                    "sudo systemctl start rgpiod)")
        else:
            self._api = self._lg
        self._ticks = [0, 0]
        self._edge_ns: list[int | None] = [None, None]
        self._arrived: deque[tuple[int, int]] = deque()
        self._offset_s: float | None = None
        self._callbacks: list[Any] = []
        self._duty = (0.0, 0.0)
        self._levels: dict[int, float] = {}
        """What each motor pin was last set to (a level, or an enable's PWM percent)."""
        self._heard_s = float("-inf")
        self._closed = False
        self._handle = -1
        self._button_level = 0
        self._guard(self._setup, "set up the GPIO pins")
        log.info("lg connected: %s", self.where)

    def _setup(self) -> None:
        lg, api, p = self._lg, self._api, self.pins
        try:
            status = api.gpiochip_open(self._chip)
        except self._errors as exc:
            raise HardwareError(f"lg failed to open gpiochip{self._chip}: {exc}{self._chip_hint()}") from exc
        if isinstance(status, int) and status < 0:
            raise HardwareError(f"lg refused to open gpiochip{self._chip}: {self._lg.error_text(status)} "
                                f"({status}){self._chip_hint()}")
        self._handle = status
        h = self._handle
        for gpio in (p.in1, p.in2, p.in3, p.in4, p.ena, p.enb):
            self._check(api.gpio_claim_output(h, gpio, 0), f"claim GPIO {gpio} as an output")
        for side, gpio in enumerate((p.encoder_left, p.encoder_right)):
            self._check(api.gpio_claim_alert(h, gpio, lg.BOTH_EDGES, lg.SET_PULL_UP), f"claim GPIO {gpio}")
            self._check(api.gpio_set_debounce_micros(h, gpio, p.glitch_filter_us), f"debounce GPIO {gpio}")
            self._callbacks.append(api.callback(h, gpio, lg.BOTH_EDGES, self._edge_callback(side)))
        sensors = self.sensors
        if sensors.lines:
            for side, gpio in enumerate((sensors.line_left, sensors.line_right)):
                # the modules drive their output: no pull
                self._check(api.gpio_claim_alert(h, gpio, lg.BOTH_EDGES, lg.SET_PULL_NONE),
                            f"claim GPIO {gpio}")
                self._check(api.gpio_set_debounce_micros(h, gpio, sensors.line_filter_us),
                            f"debounce GPIO {gpio}")
                self._callbacks.append(api.callback(h, gpio, lg.BOTH_EDGES, self._line_callback(side)))
        if sensors.gyro:
            self._gyro = open_gyro(self._i2c(), sensors)
        if sensors.range:
            self._ranges = TfLunaRanges(self._i2c(), sensors, self.clock)
        if p.estop is not None:  # normally closed to ground, pulled up: pressed or cut reads high
            self._check(api.gpio_claim_alert(h, p.estop, lg.BOTH_EDGES, lg.SET_PULL_UP), "claim the e-stop")
            self._check(api.gpio_set_debounce_micros(h, p.estop, p.estop_filter_us), "debounce the e-stop")
            self._callbacks.append(api.callback(h, p.estop, lg.BOTH_EDGES, self._button_callback))
            self._button_level = self._check(api.gpio_read(h, p.estop), "read the e-stop")

    # -- callbacks (lg's thread) ----------------------------------------------------------------
    def _button_callback(self, chip: int, gpio: int, level: int, timestamp: int) -> None:
        if level in (0, 1):  # an int store is atomic; the loop reads it every period
            self._button_level = level

    def _edge_callback(self, side: int) -> Callable[[int, int, int, int], None]:
        def on_edge(chip: int, gpio: int, level: int, timestamp: int) -> None:
            # lg's thread: only a deque append (atomic); the loop drains it every control period,
            # so a hundred edges a second cost the loop no wake-ups of their own
            if level in (0, 1):
                self._arrived.append((side, timestamp))

        return on_edge

    def _i2c(self) -> I2cCalls:
        return I2cCalls(self._api, (self._lg.error,), self._lg.error_text)

    def set_range_address(self, bus: int, old: int, new: int) -> None:
        """Give the TF-Luna at ``old`` on ``bus`` the address ``new`` (``gridcourier range-address``)."""
        self._guard(lambda: readdress(self._i2c(), bus, old, new), "set the range sensor's address")

    def _line_callback(self, side: int) -> Callable[[int, int, int, int], None]:
        def on_edge(chip: int, gpio: int, level: int, timestamp: int) -> None:
            if level in (0, 1):  # lg's thread: an append only, read at the next period
                self._lines.append((side, level, timestamp))

        return on_edge

    def _drain(self) -> None:
        """Count the edges lg's thread has handed over (on the loop's thread)."""
        now = self.clock.now()
        while self._arrived:
            side, timestamp_ns = self._arrived.popleft()
            offset = now - timestamp_ns / 1e9
            if self._offset_s is None or offset < self._offset_s:
                self._offset_s = offset
            self._edge_ns[side] = timestamp_ns
            self._ticks[side] += 1

    # -- failures -----------------------------------------------------------------------------
    def _chip_hint(self) -> str:
        """What to look at when the GPIO chip cannot be opened."""
        if self.where.startswith("rgpiod"):
            return f" (is lgpio_chip = {self._chip} the header's chip on the rgpiod host?)"
        return (f". Check that /dev/gpiochip{self._chip} exists (a Pi 5 on a kernel before 6.6.45 calls the "
                "header's chip gpiochip4: lgpio_chip = 4) and that this user may open it: under systemd "
                "install the drop-in gridcourier-runtime.service.d/lgpio-local.conf; by hand, add the user "
                "to the gpio group (sudo usermod -aG gpio $USER, then log in again)")

    def _check(self, status: Any, what: str) -> Any:
        if isinstance(status, int) and status < 0:
            raise HardwareError(f"lg refused to {what}: {self._lg.error_text(status)} ({status})")
        return status

    def _guard(self, action: Callable[[], Any], what: str) -> Any:
        """Run lg calls; on any failure zero the motors if possible and raise HardwareError."""
        try:
            return action()
        except HardwareError:
            self._fail()
            raise
        except self._errors as exc:
            self._fail()
            raise HardwareError(f"lg failed to {what}: {exc or type(exc).__name__}") from exc

    def _fail(self) -> None:
        """Zero the motor pins if lg still answers, then let go of everything."""
        p = self.pins
        for gpio in (p.ena, p.enb, p.in1, p.in2, p.in3, p.in4):
            try:
                if gpio in (p.ena, p.enb):
                    self._api.tx_pwm(self._handle, gpio, 0, 0)
                self._api.gpio_write(self._handle, gpio, 0)
            except Exception:  # the daemon may be gone; ExecStopPost zeroes the pins again
                log.debug("could not zero GPIO %d", gpio)
        self._release()

    def _release(self) -> None:
        self._closed = True
        for cb in self._callbacks:
            with contextlib.suppress(Exception):
                cb.cancel()
        self._callbacks.clear()
        with contextlib.suppress(Exception):
            if self._gyro >= 0:
                self._api.i2c_close(self._gyro)
        if self._ranges is not None:
            self._ranges.close()
        with contextlib.suppress(Exception):
            if self._handle >= 0:
                self._api.gpiochip_close(self._handle)
        if self._api is not self._lg:
            with contextlib.suppress(Exception):
                self._api.stop()
            # rgpio also stops at exit; against a dead daemon that would print a traceback then
            atexit.unregister(self._api.stop)

    # -- Hardware -------------------------------------------------------------------------------
    def set_duty(self, left: float, right: float) -> None:
        """Set each side's direction pins and PWM duty."""
        if self._closed:
            raise HardwareError(f"the lg connection ({self.where}) is closed")
        # in steps of half a percent: finer is lost in the motor, and each change is a round trip
        # to rgpiod (the PID moves the duty a little every period)
        duty = (round(max(-1.0, min(1.0, left)) * 200) / 200, round(max(-1.0, min(1.0, right)) * 200) / 200)
        if duty == self._duty:
            return
        p = self.pins
        h = self._handle

        def write(gpio: int, level: int) -> None:
            if self._levels.get(gpio) != level:  # each call is a round trip to rgpiod: only changes
                self._check(self._api.gpio_write(h, gpio, level), f"set GPIO {gpio}")
                self._levels[gpio] = level

        def apply() -> None:
            for value, (a, b), en in ((duty[0], (p.in1, p.in2), p.ena), (duty[1], (p.in3, p.in4), p.enb)):
                # direction low first, so the two pins of a side are never high together
                write(b if value > 0 else a, 0)
                write(a, 1 if value > 0 else 0)
                write(b, 1 if value < 0 else 0)
                percent = round(abs(value) * 100, 1)
                if self._levels.get(en) == percent:
                    continue
                if percent == 0:
                    self._check(self._api.tx_pwm(h, en, 0, 0), f"stop PWM on GPIO {en}")
                    self._check(self._api.gpio_write(h, en, 0), f"set GPIO {en}")
                else:
                    self._check(self._api.tx_pwm(h, en, p.pwm_hz, percent), f"set PWM on GPIO {en}")
                self._levels[en] = percent

        self._guard(apply, "set the motors")
        self._duty = duty

    def stop(self) -> None:
        """Zero both sides (direction pins low, PWM off); a no-op once the connection is gone."""
        if self._closed:
            return
        self._duty = (1.0, 1.0)  # force the writes even if the last duty was already zero
        self._levels.clear()
        self.set_duty(0.0, 0.0)

    def read_encoders(self) -> EncoderReading:
        """Counts so far and the clock time of each side's last edge."""
        if self._closed:
            raise HardwareError(f"the lg connection ({self.where}) is closed")
        now = self.clock.now()
        if self._api is not self._lg and now - self._heard_s >= ALIVE_EVERY_S:
            # rgpiod must still answer (a stopped robot sends it nothing else): a cheap call
            self._guard(lambda: self._check(self._api.gpio_read(self._handle, self.pins.encoder_left),
                                            "read an encoder"), "reach rgpiod")
            self._heard_s = now
        self._drain()
        offset = self._offset_s or 0.0
        edges = [None if ns is None else ns / 1e9 + offset for ns in self._edge_ns]
        return EncoderReading(self._ticks[0], self._ticks[1], edges[0], edges[1])

    def read_gyro(self) -> float | None:
        """The gyro's yaw rate, clockwise rad/s (one I2C block read); None without a gyro."""
        if self._gyro < 0:
            return None
        if self._closed:
            raise HardwareError(f"the lg connection ({self.where}) is closed")

        def read() -> float:
            count, data = self._api.i2c_read_i2c_block_data(self._gyro, GYRO_ZOUT, 2)
            return rate_rad_s(count, data, self.sensors)

        rate: float = self._guard(read, "read the gyro")
        self._heard_s = self.clock.now()
        return rate

    def read_ranges(self) -> list[RangeReading]:
        """Each TF-Luna's newest distance (one block read and a trigger each); [] without them."""
        if self._ranges is None:
            return []
        if self._closed:
            raise HardwareError(f"the lg connection ({self.where}) is closed")
        ranges = self._ranges
        readings: list[RangeReading] = self._guard(ranges.read, "read the range sensors")
        self._heard_s = self.clock.now()
        return readings

    def read_lines(self) -> list[LineEdge]:
        """The line sensors' edges since the last call, on the control clock."""
        self._drain()  # the encoders' edges tell the clocks' offset too
        arrived = []
        while self._lines:
            arrived.append(self._lines.popleft())
        now = self.clock.now()
        for _, _, timestamp_ns in arrived:  # the offset first, from all of them: then their times
            offset = now - timestamp_ns / 1e9
            if self._offset_s is None or offset < self._offset_s:
                self._offset_s = offset
        over, offset = self.sensors.line_level, self._offset_s or 0.0
        return [LineEdge(side, 1 if level == over else 0, ns / 1e9 + offset) for side, level, ns in arrived]

    def estop_pressed(self) -> bool:
        """Whether the e-stop button reads pressed (its pin high); False when none is wired."""
        return self.pins.estop is not None and self._button_level == 1

    def close(self) -> None:
        """Stop the motors, free the pins and disconnect."""
        if self._closed:
            return
        try:
            self.stop()
        except HardwareError:
            return  # _fail has let go already
        self._release()
