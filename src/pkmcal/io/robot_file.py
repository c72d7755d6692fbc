"""Robot files (TOML): the kind, its nominal geometry, the tool, plate targets and joint limits.

```
kind = "delta"       # a registered kind (pkmcal.robots.kinds()): "delta", "linear_delta", ...
name = "picker 3"    # optional: the robot's name and serial number, for reports
serial = "D-0042"
[geometry]           # mm: the kind's own keys, and the tool
base_radius = 200.0
arm_length = 500.0
rod_length = 1105.93
platform_radius = 48.02
rod_spacing = 100.0
tcp = [0.0, 0.0, -100.0]   # tool point in the plate frame
[targets]            # optional: measurement targets on the plate, plate frame, mm
T1 = [60.0, 0.0, -20.0]
[limits]             # optional: joint range in the kind's joint unit (q_min_deg for the rotary Delta,
q_min_deg = -60.0    # q_min_mm for the linear Delta), one number for every joint or a list, one per joint
q_max_deg = [80.0, 80.0, 80.0]
```

The generic keys (``kind``, ``name``, ``serial``, ``geometry.tcp``, ``[targets]``, ``[limits]``) are read
here; the rest of ``[geometry]`` goes to the kind (:attr:`pkmcal.robots.base.Kind.read_geometry`), which
then checks the whole robot (:attr:`~pkmcal.robots.base.Kind.check_robot`: the rotary Delta must be
assemblable at ``q = 0``, the linear Delta must reach the bed centre). A file may start with a UTF-8 byte
order mark. Every length of ``[geometry]`` is in millimetres: a file whose lengths are all below
:data:`METRES_LIKE_MM` looks like metres and is refused.
"""

from __future__ import annotations

from pathlib import Path

from pkmcal.io.files import read_toml
from pkmcal.robots.base import Robot

# The table's codec lives with the robots (pkmcal.robots.table: no files there); its names stay here.
from pkmcal.robots.table import MAX_ABS_LIMIT_DEG as MAX_ABS_LIMIT_DEG
from pkmcal.robots.table import MAX_ABS_MM as MAX_ABS_MM
from pkmcal.robots.table import METRES_LIKE_MM as METRES_LIKE_MM
from pkmcal.robots.table import TOP_KEYS as TOP_KEYS
from pkmcal.robots.table import joint_layout as joint_layout
from pkmcal.robots.table import robot_from_dict
from pkmcal.robots.table import robot_to_dict as robot_to_dict
from pkmcal.robots.table import robot_to_toml as robot_to_toml


def load_robot(path: str | Path) -> Robot:
    """Read a robot file.

    Parameters
    ----------
    path : str or Path
        TOML file with ``kind`` and a ``[geometry]`` table (mm), see ``docs/formats.md``.

    Returns
    -------
    Robot
        The kind's nominal geometry, the tool, the plate targets, name, serial and joint limits (internal
        units: rad for revolute joints, mm for prismatic ones).

    Raises
    ------
    PkmcalError
        Naming the file and the key, for a missing file, a file that is not UTF-8 text, bad TOML, an
        unknown kind, a missing, unknown or non-numeric key, a non-positive length, lengths that look
        like metres, a robot the kind refuses (the rotary Delta: not assemblable at ``q = 0``), or bad
        ``[limits]``.
    """
    p = Path(path)
    return robot_from_dict(read_toml(p, "robot"), source=str(p))
