"""An emulated MPU-6050 on I2C, as the emulated GPIO daemons' I2C commands reach it."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class Mpu6050:
    """The gyro's registers as a client reads and writes them; ``rate_dps`` is what it senses
    (counter-clockwise positive, as the chip lies z-up)."""

    who_am_i: int = 0x68
    rate_dps: float = 0.0
    registers: dict[int, int] = field(default_factory=lambda: {0x6B: 0x40})  # asleep at power-on

    def read(self, reg: int, count: int) -> bytes:
        """``count`` bytes from ``reg`` on (the rate registers from ``rate_dps``, 131 LSB/deg/s)."""
        counts = max(-32768, min(32767, round(self.rate_dps * 131)))
        live = {0x75: self.who_am_i, 0x47: (counts >> 8) & 0xFF, 0x48: counts & 0xFF}
        if self.registers.get(0x6B, 0x40) & 0x40:  # asleep: the data registers read zero
            live[0x47] = live[0x48] = 0
        return bytes(live.get(r, self.registers.get(r, 0)) for r in range(reg, reg + count))

    def write(self, reg: int, value: int) -> None:
        """A register write."""
        self.registers[reg] = value & 0xFF
