"""The MPU-6050's registers the robot uses, and its rate reading as the robot's yaw rate.

Pure: the backends (pigpio, lgpio) hand over their I2C calls (:mod:`runtime.hardware.i2c`). From
the register map (RM-MPU-6000A)::

    0x19 SMPLRT_DIV    4      sample rate 1 kHz / (1 + 4) = 200 Hz
    0x1A CONFIG        4      digital low-pass filter 21 Hz (the control loop reads at 50 Hz)
    0x1B GYRO_CONFIG   0      +-250 deg/s full scale: 131 LSB per deg/s
    0x6B PWR_MGMT_1    1      awake, clocked from the x gyro's PLL (steadier than the oscillator)
    0x47 GYRO_ZOUT_H   two bytes, big-endian, signed: the z axis, counter-clockwise positive
    0x75 WHO_AM_I      0x68 (0x70 MPU-6500, 0x71 MPU-9250, 0x73 MPU-9255: the same registers)
"""

from __future__ import annotations

import math

from gridcourier.runtime.config import SensorConfig
from gridcourier.runtime.hardware.hardware import HardwareError
from gridcourier.runtime.hardware.i2c import I2cCalls

WHO_AM_I = 0x75
GYRO_ZOUT = 0x47
PWR_MGMT_1 = 0x6B
SETUP = ((PWR_MGMT_1, 0x01), (0x19, 4), (0x1A, 4), (0x1B, 0))
"""Register writes, in order, that set the chip up."""
IDENTITIES = (0x68, 0x70, 0x71, 0x73)
LSB_PER_DPS = 131.0


def no_bus(sensors: SensorConfig, why: str) -> HardwareError:
    """The I2C bus cannot be opened (I2C not enabled, or no such bus)."""
    return HardwareError(f"cannot open I2C bus {sensors.gyro_bus} for the gyro at "
                         f"{sensors.gyro_address:#04x} "
                         f"({why}; is I2C enabled? sudo raspi-config nonint do_i2c 0)")


def no_answer(sensors: SensorConfig, why: str) -> HardwareError:
    """Nothing answers at the gyro's address."""
    return HardwareError(f"no gyro answers on I2C bus {sensors.gyro_bus} at {sensors.gyro_address:#04x} "
                         f"({why}; check its wiring and address: i2cdetect -y {sensors.gyro_bus})")


def check_identity(who_am_i: int, address: int) -> None:
    """Raise HardwareError unless ``who_am_i`` names a chip of this family."""
    if who_am_i not in IDENTITIES:
        raise HardwareError(f"the I2C device at {address:#04x} is not an MPU-6050-class gyro "
                            f"(WHO_AM_I reads {who_am_i:#04x}, expected one of "
                            f"{', '.join(f'{v:#04x}' for v in IDENTITIES)})")


def open_gyro(i2c: I2cCalls, sensors: SensorConfig) -> int:
    """A handle on the gyro ``sensors`` names, checked to be one and set up; HardwareError
    naming what is wrong otherwise (the handle closed again)."""
    try:
        handle = i2c.open(sensors.gyro_bus, sensors.gyro_address)
    except OSError as exc:
        raise no_bus(sensors, str(exc)) from exc
    try:
        try:
            identity = i2c.read_byte(handle, WHO_AM_I)
        except OSError as exc:
            raise no_answer(sensors, str(exc)) from exc
        check_identity(identity, sensors.gyro_address)
        try:
            for reg, value in SETUP:
                i2c.write(handle, reg, value)
        except OSError as exc:
            raise HardwareError(f"the gyro at {sensors.gyro_address:#04x} refused its set-up "
                                f"({exc})") from exc
    except HardwareError:
        i2c.close(handle)
        raise
    return handle


def rate_rad_s(count: int, zout: bytes | bytearray, sensors: SensorConfig) -> float:
    """A block read of GYRO_ZOUT (``count`` bytes, as the daemons report it) as the robot's yaw
    rate: clockwise positive, rad/s, scale corrected; HardwareError unless it is two bytes."""
    if count != 2 or len(zout) != 2:
        raise HardwareError(f"the gyro gave {count} bytes for its rate, not 2")
    raw = int.from_bytes(zout, "big", signed=True)
    ccw = math.radians(raw / LSB_PER_DPS) * sensors.gyro_scale
    return -ccw if sensors.gyro_z_up else ccw
