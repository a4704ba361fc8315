"""Modem emulators for rehearsals, by name (the same names as
:data:`link.modems.DRIVERS`).

Class names: ``sim.modems.micromodem.MicroModemEmulator``,
``sim.modems.iridium.IridiumEmulator``, ``sim.modems.transparent.TransparentEmulator``.
Each entry imports its module only when called, so an emulator whose module is
missing or broken does not break the others.
"""

from __future__ import annotations

import importlib
from typing import Callable

from corobot.sim.modems.base import EmulatorOutput, ModemEmulator


def _lazy(module: str, cls: str) -> Callable[..., ModemEmulator]:
    def make(*args, **kwargs) -> ModemEmulator:
        return getattr(importlib.import_module(module), cls)(*args, **kwargs)

    make.__name__ = cls
    make.__qualname__ = cls
    return make


EMULATORS: dict[str, Callable[..., ModemEmulator]] = {
    "micromodem": _lazy("corobot.sim.modems.micromodem", "MicroModemEmulator"),
    "iridium": _lazy("corobot.sim.modems.iridium", "IridiumEmulator"),
    "transparent": _lazy("corobot.sim.modems.transparent", "TransparentEmulator"),
}
"""Emulator name -> constructor (keyword arguments are the emulator's own)."""

__all__ = ["EMULATORS", "EmulatorOutput", "ModemEmulator"]
