"""The Raspberry Pi backend: an L298N driven and two slotted-disk encoders read through pigpiod.

This is the only module that imports ``pigpio``. Wiring (BCM numbers, the defaults of
:class:`runtime.config.PinConfig`)::

    L298N   ENA  <- GPIO12 (hardware PWM0)     IN1 <- GPIO5    IN2 <- GPIO6     left side
            ENB  <- GPIO13 (hardware PWM1)     IN3 <- GPIO16   IN4 <- GPIO20    right side
    encoder left -> GPIO17    right -> GPIO27   (pull-ups on, glitch filter on)
    optional ([sensors]): MPU-6050 and three TF-Luna on I2C bus 1 (GPIO2/3) through pigpiod's I2C
    commands, and line sensors on GPIO23/24 with timestamped edges like the encoders'

    side forward:  IN1=1 IN2=0      reverse: IN1=0 IN2=1      stop: IN1=0 IN2=0, ENA duty 0

Encoder edges arrive on pigpio's callback thread with a 32-bit microsecond tick; they wait in a
deque and are counted and unwrapped at the next encoder read (every control period), so the
counts are only ever touched on the loop's thread::

    tick (us, 32-bit)   ... 4294967290 | 4 ...      wraps every 71.6 minutes
    unwrapped (us)      ... 4294967290 | 4294967300 (delta taken modulo 2**32)

Any pigpio failure (the daemon gone, a refused command) stops the motors if it still can and
raises :class:`runtime.hardware.hardware.HardwareError`: pigpiod keeps PWM running after its client dies,
so a silent failure would leave the robot driving.
"""

from __future__ import annotations

import contextlib
import logging
import struct
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from gridcourier.runtime.config import PinConfig, SensorConfig
from gridcourier.runtime.hardware.hardware import Clock, EncoderReading, HardwareError, LineEdge, RangeReading
from gridcourier.runtime.hardware.i2c import I2cCalls
from gridcourier.runtime.hardware.mpu6050 import GYRO_ZOUT, open_gyro, rate_rad_s
from gridcourier.runtime.hardware.tfluna import TfLunaRanges, readdress

log = logging.getLogger(__name__)

_WRAP = 1 << 32

#: How often the daemon's tick is read (which also checks that pigpiod still answers), seconds.
TICK_EVERY_S = 0.1


def _pigpio() -> Any:
    try:
        import pigpio
    except ImportError as exc:
        raise HardwareError("the pigpio backend needs the pigpio package (pip install pigpio)") from exc
    return pigpio


class PigpioHardware:
    """:class:`runtime.hardware.hardware.Hardware` on a Raspberry Pi through the pigpio daemon."""

    def __init__(self, pins: PinConfig, clock: Clock, *, host: str = "127.0.0.1", port: int = 8888,
                 connect_attempts: int = 5, retry_delay_s: float = 0.5,
                 pi_factory: Callable[..., Any] | None = None, sensors: SensorConfig | None = None) -> None:
        self.pins = pins
        self.sensors = sensors or SensorConfig()
        self._gyro: int | None = None  # the gyro's I2C handle
        self._ranges: TfLunaRanges | None = None
        self._lines: deque[tuple[int, int, int]] = deque()
        """Line sensor edges from pigpio's thread, (sensor, level, tick), not yet read."""
        self.clock = clock
        self._pigpio = _pigpio()
        factory = pi_factory or self._pigpio.pi
        self._pi = self._connect(factory, host, port, connect_attempts, retry_delay_s)
        self._ticks = [0, 0]
        self._last_raw: list[int | None] = [None, None]
        self._edge_us: list[int | None] = [None, None]
        self._callbacks: list[Any] = []
        self._arrived: deque[tuple[int, int]] = deque()
        """Edges from pigpio's thread, (side, tick), not yet counted."""
        self._duty = (0.0, 0.0)
        self._levels: dict[int, float] = {}
        """What each motor pin was last set to (a level, or an enable's duty)."""
        self._closed = False
        self._button_level = 0  # the e-stop input's level: 1 is pressed (or a cut wire)
        self._guard(self._setup, "set up the GPIO pins")
        # Map pigpio's microsecond tick onto the control clock.
        raw = self._guard(lambda: self._pi.get_current_tick(), "read the tick")
        self._tick_base = raw
        self._tick_unwrapped = 0
        self._clock_base = clock.now()
        self._tick_read_s = self._clock_base
        log.info("pigpio connected at %s:%d (hardware revision %s)", host, port,
                 self._guard(lambda: self._pi.get_hardware_revision(), "read the revision"))

    # -- connection and setup ----------------------------------------------------------------
    def _connect(self, factory: Callable[..., Any], host: str, port: int, attempts: int,
                 delay_s: float) -> Any:
        for attempt in range(1, attempts + 1):
            pi = factory(host, port, show_errors=False)
            if pi.connected:
                return pi
            log.warning("pigpiod at %s:%d not reachable (attempt %d of %d)", host, port, attempt,
                        attempts)
            if attempt < attempts:
                time.sleep(delay_s * attempt)
        raise HardwareError(f"cannot connect to pigpiod at {host}:{port} after {attempts} attempts "
                            "(is pigpiod running? sudo systemctl start pigpiod)")

    def _setup(self) -> None:
        pg, p = self._pigpio, self.pins
        for gpio in (p.in1, p.in2, p.in3, p.in4, p.ena, p.enb):
            self._pi.set_mode(gpio, pg.OUTPUT)
            self._pi.write(gpio, 0)
        if not p.hardware_pwm:
            for gpio in (p.ena, p.enb):
                self._pi.set_PWM_frequency(gpio, p.pwm_hz)
                self._pi.set_PWM_range(gpio, p.pwm_range)
                self._pi.set_PWM_dutycycle(gpio, 0)
        for side, gpio in enumerate((p.encoder_left, p.encoder_right)):
            self._pi.set_mode(gpio, pg.INPUT)
            self._pi.set_pull_up_down(gpio, pg.PUD_UP)
            self._pi.set_glitch_filter(gpio, p.glitch_filter_us)
            self._callbacks.append(self._pi.callback(gpio, pg.EITHER_EDGE, self._edge_callback(side)))
        sensors = self.sensors
        if sensors.lines:
            for side, gpio in enumerate((sensors.line_left, sensors.line_right)):
                self._pi.set_mode(gpio, pg.INPUT)
                self._pi.set_pull_up_down(gpio, pg.PUD_OFF)  # the modules drive their output
                self._pi.set_glitch_filter(gpio, sensors.line_filter_us)
                self._callbacks.append(self._pi.callback(gpio, pg.EITHER_EDGE, self._line_callback(side)))
        if sensors.gyro:
            self._gyro = open_gyro(self._i2c(), sensors)
        if sensors.range:
            self._ranges = TfLunaRanges(self._i2c(), sensors, self.clock)
        if p.estop is not None:  # normally closed to ground, pulled up: pressed or cut reads high
            self._pi.set_mode(p.estop, pg.INPUT)
            self._pi.set_pull_up_down(p.estop, pg.PUD_UP)
            self._pi.set_glitch_filter(p.estop, p.estop_filter_us)
            self._callbacks.append(self._pi.callback(p.estop, pg.EITHER_EDGE, self._button_callback))
            self._button_level = int(self._pi.read(p.estop))

    def _button_callback(self, gpio: int, level: int, tick: int) -> None:
        # pigpio's thread: an int store is atomic, and the loop reads it every period
        if level in (0, 1):
            self._button_level = level

    def _edge_callback(self, side: int) -> Callable[[int, int, int], None]:
        def on_edge(gpio: int, level: int, tick: int) -> None:
            # pigpio's thread: only a deque append (atomic), never the counts; the loop drains it
            # at every encoder read, so the edges cost the loop no wake-ups of their own
            if level in (0, 1):
                self._arrived.append((side, tick))

        return on_edge

    def _line_callback(self, side: int) -> Callable[[int, int, int], None]:
        def on_edge(gpio: int, level: int, tick: int) -> None:
            if level in (0, 1):  # pigpio's thread: an append only, read at the next period
                self._lines.append((side, level, tick))

        return on_edge

    def _i2c(self) -> I2cCalls:
        return I2cCalls(self._pi, (self._pigpio.error,), self._pigpio.error_text)

    def set_range_address(self, bus: int, old: int, new: int) -> None:
        """Give the TF-Luna at ``old`` on ``bus`` the address ``new`` (``gridcourier range-address``)."""
        self._guard(lambda: readdress(self._i2c(), bus, old, new), "set the range sensor's address")

    def _count(self, side: int, tick: int) -> None:
        last = self._last_raw[side]
        self._last_raw[side] = tick
        delta = 0 if last is None else (tick - last) % _WRAP
        base = self._edge_us[side]
        self._edge_us[side] = (self._unwrap_now(tick) if base is None else base + delta)
        self._ticks[side] += 1

    def _unwrap_now(self, tick: int) -> int:
        """Microseconds since start for a raw tick near the last one read (either side of it)."""
        diff = (tick - self._tick_base) % _WRAP
        if diff >= _WRAP // 2:
            diff -= _WRAP
        return self._tick_unwrapped + diff

    def _guard(self, action: Callable[[], Any], what: str) -> Any:
        """Run a pigpio call; on any failure stop the motors if possible and raise HardwareError."""
        try:
            result = action()
        except HardwareError:
            self._fail()
            raise
        except (self._pigpio.error, OSError, struct.error) as exc:
            self._fail()
            raise HardwareError(f"pigpio failed to {what}: {exc or type(exc).__name__}") from exc
        if isinstance(result, int) and result < 0:
            self._fail()
            raise HardwareError(f"pigpio refused to {what}: error {result}")
        return result

    def _fail(self) -> None:
        """Zero the motor pins if the daemon still answers, then drop the connection."""
        p = self.pins
        for gpio in (p.ena, p.enb, p.in1, p.in2, p.in3, p.in4):
            try:
                self._pi.write(gpio, 0)
            except Exception:  # the daemon may be gone; ExecStopPost zeroes the pins with pigs
                log.debug("could not zero GPIO %d", gpio)
        self._closed = True
        # Also ends pigpio's notification thread, which would otherwise spin on a dead socket.
        with contextlib.suppress(Exception):
            self._pi.stop()

    # -- Hardware ----------------------------------------------------------------------------
    def set_duty(self, left: float, right: float) -> None:
        """Set each side's direction pins and PWM duty."""
        if self._closed:
            raise HardwareError("the pigpio connection is closed")
        # in steps of a thousandth: finer is lost in the motor, and each change is a round trip to
        # pigpiod (the PID moves the duty a little every period)
        duty = (round(max(-1.0, min(1.0, left)), 3), round(max(-1.0, min(1.0, right)), 3))
        if duty == self._duty:
            return
        p = self.pins
        for value, (a, b), en in ((duty[0], (p.in1, p.in2), p.ena), (duty[1], (p.in3, p.in4), p.enb)):
            self._write(b if value > 0 else a, 0)  # the side's other pin low first: never both high
            self._write(a, 1 if value > 0 else 0)
            self._write(b, 1 if value < 0 else 0)
            if self._levels.get(en) != abs(value):
                self._set_pwm(en, abs(value))
                self._levels[en] = abs(value)
        self._duty = duty

    def _write(self, gpio: int, level: int) -> None:
        if self._levels.get(gpio) == level:  # only what changed: each write is a round trip
            return
        self._guard(lambda: self._pi.write(gpio, level), f"set GPIO {gpio}")
        self._levels[gpio] = level

    def _set_pwm(self, gpio: int, fraction: float) -> None:
        p = self.pins
        if p.hardware_pwm:
            self._guard(lambda: self._pi.hardware_PWM(gpio, p.pwm_hz, round(fraction * 1_000_000)),
                        "set hardware PWM")
        else:
            self._guard(lambda: self._pi.set_PWM_dutycycle(gpio, round(fraction * p.pwm_range)),
                        "set PWM")

    def stop(self) -> None:
        """Zero both sides (direction pins low, duty 0); a no-op once the connection is gone."""
        if self._closed:
            return
        self._duty = (1.0, 1.0)  # force the write even if the last duty was already zero
        self._levels.clear()
        self.set_duty(0.0, 0.0)

    def read_encoders(self) -> EncoderReading:
        """Counts so far and the clock time of each side's last edge; checks the daemon is alive."""
        if self._closed:
            raise HardwareError("the pigpio connection is closed")
        now = self.clock.now()
        if now - self._tick_read_s >= TICK_EVERY_S:
            # the daemon must still answer, and its tick is needed to unwrap the edges' ticks (a
            # read every 35 minutes would do for that): a round trip ten times a second
            raw = self._guard(lambda: self._pi.get_current_tick(), "read the tick")
            self._tick_unwrapped += (raw - self._tick_base) % _WRAP
            self._tick_base = raw
            self._tick_read_s = now
        while self._arrived:
            self._count(*self._arrived.popleft())
        edges = [None if us is None else self._clock_base + us / 1e6 for us in self._edge_us]
        return EncoderReading(self._ticks[0], self._ticks[1], edges[0], edges[1])

    def read_gyro(self) -> float | None:
        """The gyro's yaw rate, clockwise rad/s (one I2C block read); None without a gyro."""
        if self._gyro is None:
            return None
        if self._closed:
            raise HardwareError("the pigpio connection is closed")
        handle = self._gyro
        def read() -> float:
            count, data = self._pi.i2c_read_i2c_block_data(handle, GYRO_ZOUT, 2)
            return rate_rad_s(count, data, self.sensors)

        rate: float = self._guard(read, "read the gyro")
        return rate

    def read_ranges(self) -> list[RangeReading]:
        """Each TF-Luna's newest distance (one block read and a trigger each); [] without them."""
        if self._ranges is None:
            return []
        if self._closed:
            raise HardwareError("the pigpio connection is closed")
        ranges = self._ranges
        readings: list[RangeReading] = self._guard(ranges.read, "read the range sensors")
        return readings

    def read_lines(self) -> list[LineEdge]:
        """The line sensors' edges since the last call, on the control clock."""
        edges = []
        over = self.sensors.line_level
        while self._lines:
            side, level, tick = self._lines.popleft()
            t = self._clock_base + self._unwrap_now(tick) / 1e6
            edges.append(LineEdge(side, 1 if level == over else 0, t))
        return edges

    def estop_pressed(self) -> bool:
        """Whether the e-stop button reads pressed (its pin high); False when none is wired."""
        return self.pins.estop is not None and self._button_level == 1

    def close(self) -> None:
        """Stop the motors, cancel the callbacks and disconnect."""
        if self._closed:
            return
        try:
            self.stop()
        except HardwareError:
            return  # _fail already dropped the connection
        finally:
            self._closed = True
        for cb in self._callbacks:
            try:
                cb.cancel()
            except Exception:
                log.debug("callback cancel failed during close")
        if self._gyro is not None:
            with contextlib.suppress(Exception):
                self._pi.i2c_close(self._gyro)
        if self._ranges is not None:
            self._ranges.close()
        with contextlib.suppress(Exception):
            self._pi.stop()
