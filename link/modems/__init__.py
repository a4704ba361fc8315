"""Modem drivers for the split link, by name.

Class names: ``link.modems.micromodem.MicroModemDriver``,
``link.modems.iridium.IridiumDriver``, ``link.modems.transparent.TransparentDriver``.
Each entry imports its module only when called, so a driver whose module is
missing or broken does not break the others (or ``corobot link --help``).
"""

from __future__ import annotations

import importlib
from typing import Callable

from corobot.link.modems.base import DriverOutput, ModemDriver


def _lazy(module: str, cls: str) -> Callable[..., ModemDriver]:
    def make(*args, **kwargs) -> ModemDriver:
        return getattr(importlib.import_module(module), cls)(*args, **kwargs)

    make.__name__ = cls
    make.__qualname__ = cls
    return make


DRIVERS: dict[str, Callable[..., ModemDriver]] = {
    "micromodem": _lazy("corobot.link.modems.micromodem", "MicroModemDriver"),
    "iridium": _lazy("corobot.link.modems.iridium", "IridiumDriver"),
    "transparent": _lazy("corobot.link.modems.transparent", "TransparentDriver"),
}
"""Driver name -> constructor (keyword arguments are the driver's own)."""

__all__ = ["DRIVERS", "DriverOutput", "ModemDriver"]
