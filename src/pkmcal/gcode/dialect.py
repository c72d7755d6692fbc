"""The firmware dialects of G-code the filter reads (:class:`Dialect`, :data:`DIALECTS`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pkmcal.errors import PkmcalError


def _below_bed(z_mm: float) -> str:
    """The message for a move whose nozzle goes below the bed (``z_mm < 0``, mm)."""
    return (
        f"the move goes to z = {z_mm:.6g} mm, below the bed (z = 0): the nozzle would hit it (Klipper "
        "refuses moves below its minimum_z_position, 0 by default); correct the program or its Z offset"
    )


@dataclass(frozen=True)
class Dialect:
    """What a firmware's G-code interpreter does that the filter must follow.

    Attributes
    ----------
    name, title : str
        The firmware's name on the command line and in messages.
    extrusion : {"either", "last", "own"}
        When ``E`` is relative: ``"either"`` (Klipper) when ``G91`` or ``M83`` is in force (two independent
        flags); ``"last"`` (Marlin) by the last of ``G90`` / ``G91`` / ``M82`` / ``M83`` (``G90`` and
        ``G91`` set the extruder too); ``"own"`` (RepRapFirmware) by ``M82`` / ``M83`` alone.
    inches : bool
        Whether the firmware accepts ``G20`` (Klipper refuses it).
    """

    name: str
    title: str
    extrusion: Literal["either", "last", "own"]
    inches: bool


#: The dialects of the firmware pkmcal knows, by firmware name.
DIALECTS: dict[str, Dialect] = {
    "klipper": Dialect("klipper", "Klipper", "either", inches=False),
    "marlin": Dialect("marlin", "Marlin", "last", inches=True),
    "reprap": Dialect("reprap", "RepRapFirmware", "own", inches=True),
}


def dialect_of(firmware: str) -> Dialect:
    """The G-code dialect of ``firmware``, or an error naming the known ones."""
    if firmware not in DIALECTS:
        raise PkmcalError(
            f"no G-code dialect for firmware {firmware!r}; the filter knows {', '.join(DIALECTS)}"
        )
    return DIALECTS[firmware]
