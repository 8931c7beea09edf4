"""A backend's I2C calls as the sensor drivers use them (the MPU-6050, the TF-Luna).

pigpio and lg name them alike (``i2c_open``, ``i2c_read_byte_data``, ``i2c_read_i2c_block_data``,
``i2c_write_byte_data``, ``i2c_close``) but tell a failure differently: pigpio raises its error, lg
raises its own or returns a negative status. Here every failure is an OSError in the library's
words, for the driver to name what failed.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any


class I2cCalls:
    """One backend's I2C calls, with its way of telling a failure: pigpio raises its error, lg
    raises its own or returns a negative status."""

    def __init__(self, api: Any, errors: tuple[type[BaseException], ...],
                 error_text: Callable[[int], str]) -> None:
        self.api, self.errors, self.error_text = api, errors, error_text

    def call(self, action: Callable[[], Any]) -> Any:
        """The result of ``action``; OSError (with the library's words) on a failure."""
        try:
            result = action()
        except self.errors as exc:
            raise OSError(str(exc).strip("'\"") or type(exc).__name__) from exc
        status = result[0] if isinstance(result, tuple) else result
        if isinstance(status, int) and status < 0:
            raise OSError(self.error_text(status))
        return result

    def open(self, bus: int, address: int) -> int:
        handle: int = self.call(lambda: self.api.i2c_open(bus, address, 0))
        return handle

    def read_byte(self, handle: int, reg: int) -> int:
        value: int = self.call(lambda: self.api.i2c_read_byte_data(handle, reg))
        return value

    def read(self, handle: int, reg: int, count: int) -> bytes:
        got, data = self.call(lambda: self.api.i2c_read_i2c_block_data(handle, reg, count))
        if got != count or len(data) != count:
            raise OSError(f"{got} bytes where {count} were asked for")
        return bytes(data)

    def write(self, handle: int, reg: int, value: int) -> None:
        self.call(lambda: self.api.i2c_write_byte_data(handle, reg, value))

    def close(self, handle: int) -> None:
        with contextlib.suppress(OSError):  # closing what is gone
            self.call(lambda: self.api.i2c_close(handle))
