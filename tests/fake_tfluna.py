"""An emulated Benewake TF-Luna on I2C, as the emulated GPIO daemons' I2C commands reach it.

Its registers as the product manual's table gives them: the data block (DIST, AMP, TEMP, TICK,
little-endian) from what it senses, ranging continuously at power-up or once per trigger in
trigger mode; its address (SLAVE_ADDR) saved by SAVE and taken at the next REBOOT."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class TfLuna:
    """``distance_cm`` and ``amp`` are what it senses; ``address`` is where it answers now."""

    address: int = 0x10
    distance_cm: int = 120
    amp: int = 2000
    ranging: bool = True
    """False: a sensor that has stopped ranging (its data block keeps its last ranging)."""
    registers: dict[int, int] = field(default_factory=dict)
    saved: dict[int, int] = field(default_factory=dict)
    """What SAVE kept: a REBOOT starts from it."""
    tick: int = 0
    rangings: int = 0
    writes: list[tuple[int, int]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.registers = {0x22: self.address, 0x23: 0, 0x25: 1, **self.registers}
        self.saved = dict(self.registers)
        self._range()

    def _range(self) -> None:
        if not self.ranging:
            return
        self.rangings += 1
        self.tick = (self.tick + 10) & 0xFFFF  # its millisecond time stamp
        block = (self.distance_cm, self.amp, 0x0A00, self.tick)  # 0x0A00: 64 degrees C, in 1/8s
        for n, value in enumerate(block):
            self.registers[2 * n] = value & 0xFF
            self.registers[2 * n + 1] = (value >> 8) & 0xFF

    def read(self, reg: int, count: int) -> bytes:
        """``count`` bytes from ``reg`` on; in continuous mode each read of the data sees a new
        ranging (it ranges at 100 Hz, faster than anyone reads it here)."""
        if reg == 0x00 and self.registers.get(0x23) == 0 and self.registers.get(0x25) == 1:
            self._range()
        return bytes(self.registers.get(r, 0) for r in range(reg, reg + count))

    def write(self, reg: int, value: int) -> None:
        """A register write: TRIGGER ranges once, SAVE keeps the settings, REBOOT takes them."""
        value &= 0xFF
        self.writes.append((reg, value))
        if reg == 0x24:
            if value == 1 and self.registers.get(0x23) == 1 and self.registers.get(0x25) == 1:
                self._range()
        elif reg == 0x20:
            if value == 1:
                self.saved = {r: v for r, v in self.registers.items() if r >= 0x20}
        elif reg == 0x21:
            if value == 2:  # a reboot: the saved settings, its saved address
                self.registers = {**self.registers, **self.saved}
                self.address = self.registers[0x22]
        elif reg == 0x22:
            if 0x08 <= value <= 0x77:  # an invalid address leaves the register as it was
                self.registers[reg] = value
        else:
            self.registers[reg] = value


def device_at(devices: dict[tuple[int, int], object], bus: int, address: int) -> object | None:
    """What answers at ``address`` on ``bus``: a TF-Luna where it now is (its address moves when
    it reboots), anything else where it was put."""
    for (on_bus, at), device in devices.items():
        if on_bus == bus and getattr(device, "address", at) == address:
            return device
    return None
