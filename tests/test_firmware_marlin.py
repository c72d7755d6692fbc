"""Marlin: its published delta kinematics and homing, export fit with its sign rule, M503, import."""

from __future__ import annotations

import numpy as np
import pytest

from pkmcal.errors import PkmcalError
from pkmcal.robots import model_of
from pkmcal.robots.base import Robot
from pkmcal.robots.firmware import ImportOptions
from pkmcal.robots.linear_delta.complete import LinearDeltaGeometry
from pkmcal.robots.linear_delta.firmware.core import carriage, nozzle
from pkmcal.robots.linear_delta.firmware.fit import print_volume_grid
from pkmcal.robots.linear_delta.firmware.marlin import FIT_KEYS, SETTING_UNITS, Marlin

MARLIN = Marlin()
H = 30.0  # nozzle below the effector's rod joints (mm)
Q_HOME = np.array([521.0, 520.4, 519.7])  # pkmcal joints at the endstops (mm)

#: Settings of a printer; endstop A is positive, which Marlin's M666 refuses but its motion allows: the
#: export must write the same motion with adjustments <= 0.
SETTINGS = {
    "delta_height": 250.0,
    "diagonal_rod": 300.0,
    "delta_radius": 140.4,
    "angle_trim_a": 0.2,
    "angle_trim_b": -0.15,
    "angle_trim_c": 0.05,
    "rod_trim_a": 0.35,
    "rod_trim_b": -0.2,
    "rod_trim_c": 0.1,
    "endstop_a": 0.25,
    "endstop_b": -0.4,
    "endstop_c": -0.1,
}
WITH_PROBE = {**SETTINGS, "endstop_a": 0.0, "probe_offset_z": -1.5}


# ---------------------------------------------------------------------------------------------------
# Marlin's published kinematics, written from Marlin/src/module/delta.cpp (recalc_delta_settings,
# forward_kinematics), delta.h (DELTA_Z) and module/motion.cpp (homeaxis: each carriage moves
# delta_endstop_adj from its endstop; set_axis_is_at_home: z = delta_height - probe.offset.z),
# independently of pkmcal's code.
# ---------------------------------------------------------------------------------------------------
class PublishedMarlin:
    def __init__(self, s: dict[str, float]) -> None:
        r = s["delta_radius"]
        self.tower = np.array(
            [
                [
                    np.cos(np.radians(a + s[f"angle_trim_{t}"])) * r,
                    np.sin(np.radians(a + s[f"angle_trim_{t}"])) * r,
                ]
                for a, t in ((210, "a"), (330, "b"), (90, "c"))
            ]
        )
        self.rod2 = (s["diagonal_rod"] + np.array([s["rod_trim_a"], s["rod_trim_b"], s["rod_trim_c"]])) ** 2
        home_z = s["delta_height"] - s.get("probe_offset_z", 0.0)
        at_home = home_z + np.sqrt(self.rod2 - r**2)  # DELTA_Z of (0, 0, home_z)
        self.homed = at_home - np.array([s["endstop_a"], s["endstop_b"], s["endstop_c"]])

    def delta_z(self, p: np.ndarray) -> np.ndarray:
        d2 = (self.tower[:, 0] - p[:, 0:1]) ** 2 + (self.tower[:, 1] - p[:, 1:2]) ** 2
        return p[:, 2:3] + np.sqrt(self.rod2 - d2)

    def forward(self, z: np.ndarray) -> np.ndarray:
        out = []
        ta, tb, tc = self.tower
        for z1, z2, z3 in z:
            p12 = np.array([tb[0] - ta[0], tb[1] - ta[1], z2 - z1])
            d2 = p12 @ p12
            inv_d = 1 / np.sqrt(d2)
            ex = p12 * inv_d
            p13 = np.array([tc[0] - ta[0], tc[1] - ta[1], z3 - z1])
            i = ex @ p13
            ey = p13 - ex * i
            j2 = ey @ ey
            inv_j = 1 / np.sqrt(j2)
            ey = ey * inv_j
            ez = np.cross(ex, ey)
            xn = (self.rod2[0] - self.rod2[1] + d2) * inv_d * 0.5
            yn = ((self.rod2[0] - self.rod2[2] + i * i + j2) * 0.5 - i * xn) * inv_j
            zn = np.sqrt(self.rod2[0] - xn * xn - yn * yn)
            out.append(np.array([ta[0], ta[1], z1]) + ex * xn + ey * yn - ez * zn)
        return np.array(out)


def _robot(table: dict[str, object] | None = None) -> Robot:
    g = LinearDeltaGeometry(tcp=(0.0, 0.0, -H))
    fw = {"name": "marlin", "q_home_mm": Q_HOME.tolist()} if table is None else table
    return Robot(kind="linear_delta", geometry=g, tool=g.tcp, firmware=fw)


def _printer(s: dict[str, float], robot: Robot) -> np.ndarray:
    """Classical errors of a printer that moves exactly as Marlin with settings ``s`` believes."""
    pub = PublishedMarlin(s)
    g = robot.geometry
    dk = np.zeros((3, 4))
    dk[:, 0] = H + pub.homed - Q_HOME
    dk[:, 1] = np.radians([s["angle_trim_a"], s["angle_trim_b"], s["angle_trim_c"]])
    dk[:, 2] = s["delta_radius"] - g.delta_radius
    dk[:, 3] = np.sqrt(pub.rod2) - g.rod_length
    return dk.reshape(-1)


def _targets(n: int = 200, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r = 120.0 * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * np.pi, n)
    return np.c_[r * np.cos(a), r * np.sin(a), rng.uniform(0, 150, n)]


# ------------------------------------------------------------------------------------------ kinematics
@pytest.mark.parametrize("settings", [SETTINGS, WITH_PROBE])
def test_kinematics_and_homing_are_the_published_ones(settings: dict[str, float]) -> None:
    pub = PublishedMarlin(settings)
    core = MARLIN.delta(settings)
    x = _targets()
    np.testing.assert_allclose(core.homed, pub.homed, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(core.tilt, [0.0, 0.0])
    s = pub.delta_z(x)
    np.testing.assert_allclose(carriage(core, x), s, rtol=0, atol=1e-10)
    np.testing.assert_allclose(nozzle(core, s), pub.forward(s), rtol=0, atol=1e-8)
    np.testing.assert_allclose(pub.forward(s), x, rtol=0, atol=1e-8)


def test_probe_offset_lowers_the_homed_nozzle() -> None:
    robot = _robot()
    x = np.array([[10.0, 20.0, 3.0]])
    a = MARLIN.joints_of(x, WITH_PROBE, robot)
    b = MARLIN.joints_of(x, {**WITH_PROBE, "probe_offset_z": 0.0}, robot)
    # Homed at z = H - p_z = H + 1.5: every target is 1.5 mm lower on the physical printer.
    np.testing.assert_allclose(a - b, [[-1.5, -1.5, -1.5]], atol=1e-12)


def test_nominal_settings_are_pkmcals_nominal_printer() -> None:
    for table in (None, {"name": "marlin", "q_home_mm": Q_HOME.tolist(), "probe_offset_z": -2.0}):
        robot = _robot(table)
        nominal = MARLIN.nominal_settings(robot)
        assert max(nominal[k] for k in ("endstop_a", "endstop_b", "endstop_c")) == 0.0
        assert ("probe_offset_z" in nominal) == (table is not None)
        x = _targets()
        want = model_of(robot, "classical").inverse_joints(x, np.zeros(12))
        np.testing.assert_allclose(MARLIN.joints_of(x, nominal, robot), want, rtol=0, atol=1e-9)


# ------------------------------------------------------------------------------------------ export
@pytest.mark.parametrize("settings", [SETTINGS, WITH_PROBE])
def test_export_reproduces_a_printer_that_follows_the_firmware(settings: dict[str, float]) -> None:
    table: dict[str, object] = {"name": "marlin", "q_home_mm": Q_HOME.tolist()}
    if "probe_offset_z" in settings:
        table["probe_offset_z"] = settings["probe_offset_z"]
    robot = _robot(table)
    dk = _printer(settings, robot)
    model = model_of(robot, "classical")
    fit = MARLIN.fit(model, dk, robot)
    assert fit.layout.names == FIT_KEYS
    assert fit.max_mm < 1e-6
    out = fit.settings
    for x in (print_volume_grid(robot), _targets(300, seed=5)):
        pub = PublishedMarlin(out)
        q = pub.delta_z(x) - pub.homed + Q_HOME
        np.testing.assert_allclose(model.forward_operational(q, dk), x, rtol=0, atol=1e-6)
    # Marlin's sign rule: the largest adjustment is 0, the delta height lowered by as much; the rods as
    # their mean and trims of zero mean. The same motion as the printer's settings.
    adj = np.array([settings[k] for k in ("endstop_a", "endstop_b", "endstop_c")])
    trims = np.array([settings[k] for k in ("rod_trim_a", "rod_trim_b", "rod_trim_c")])
    assert max(out["endstop_a"], out["endstop_b"], out["endstop_c"]) == 0.0
    assert out["delta_height"] == pytest.approx(settings["delta_height"] - adj.max(), abs=1e-7)
    np.testing.assert_allclose([out[f"endstop_{t}"] for t in "abc"], adj - adj.max(), atol=1e-7)
    assert out["diagonal_rod"] == pytest.approx(settings["diagonal_rod"] + trims.mean(), abs=1e-7)
    np.testing.assert_allclose([out[f"rod_trim_{t}"] for t in "abc"], trims - trims.mean(), atol=1e-7)
    for k in ("delta_radius", "angle_trim_a", "angle_trim_b", "angle_trim_c"):
        assert out[k] == pytest.approx(settings[k], abs=1e-7), k
    assert out.get("probe_offset_z") == settings.get("probe_offset_z")
    MARLIN.read_settings(MARLIN.format(out), "export")  # Marlin accepts what the export writes


def test_normalised_keeps_the_motion() -> None:
    n = MARLIN.normalised(SETTINGS)
    a, b = MARLIN.delta(n), MARLIN.delta(SETTINGS)
    np.testing.assert_allclose(a.homed, b.homed, atol=1e-12)
    np.testing.assert_allclose(a.arms, b.arms, atol=1e-12)


# ------------------------------------------------------------------------------------------ settings
M503 = """Send: M503
Recv: echo:; Linear Units:
Recv: echo:  G21 ; (mm)
Recv: echo:; Steps per unit:
Recv: echo:  M92 X80.00 Y80.00 Z80.00 E93.00
Recv: echo:; Endstop adjustment:
Recv: echo:  M666 X0.00 Y-0.65 Z-0.35
Recv: echo:; Delta config: L<diagonal rod> R<radius> H<height> S<segments/s> XYZ<angle trim> ABC<rod trim>
Recv: echo:  M665 L300.00 R140.40 H249.75 S200.00 X0.20 Y-0.15 Z0.05 A0.35 B-0.20 C0.10
Recv: echo:; Z-Probe Offset:
Recv: echo:  M851 X0.00 Y0.00 Z-1.50 ; (mm)
Recv: ok
"""
M503_SETTINGS = {**SETTINGS, "delta_height": 249.75, "endstop_a": 0.0, "endstop_b": -0.65, "endstop_c": -0.35}


def test_read_settings_of_an_m503_report() -> None:
    assert MARLIN.read_settings(M503, "m503.txt") == {**M503_SETTINGS, "probe_offset_z": -1.5}
    plain = "\n".join(ln.removeprefix("Recv: ").removeprefix("echo:") for ln in M503.splitlines())
    assert MARLIN.read_settings(plain, "m503.txt") == {**M503_SETTINGS, "probe_offset_z": -1.5}


def test_format_then_read_round_trips() -> None:
    s = {**M503_SETTINGS, "probe_offset_z": -1.5}
    text = MARLIN.format(s)
    assert text.splitlines() == [
        "M665 H249.75000 L300.00000 R140.40000 X0.20000 Y-0.15000 Z0.05000 A0.35000 B-0.20000 C0.10000",
        "M666 X0.00000 Y-0.65000 Z-0.35000",
        "M851 Z-1.50000",
    ]
    assert MARLIN.read_settings(text, "export") == s
    odd = {k: v - 1.23456789e-4 for k, v in s.items()}
    back = MARLIN.read_settings(MARLIN.format(odd), "export")
    for k in odd:
        assert back[k] == pytest.approx(odd[k], abs=5e-6), k
    assert MARLIN.format(back) == MARLIN.format(odd)
    assert "M851" not in MARLIN.format(M503_SETTINGS)


def test_format_refuses_what_marlin_refuses() -> None:
    with pytest.raises(PkmcalError, match=r"Marlin refuses endstop adjustments > 0 \(endstop_a = 0.25 mm\)"):
        MARLIN.format(SETTINGS)


def test_export_text_shows_the_settings_before() -> None:
    robot = _robot({"name": "marlin", "q_home_mm": Q_HOME.tolist(), **M503_SETTINGS})
    new = {**M503_SETTINGS, "delta_radius": 140.5}
    lines = MARLIN.export_text(new, robot).splitlines()
    assert lines[0].startswith("M665 H249.75000 L300.00000 R140.50000")
    assert "; before: " + MARLIN.format(M503_SETTINGS).splitlines()[0] in lines


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("echo:  M666 X0 Y0 Z0\n", "no M665 line"),
        ("M665 L300 R140\n", r"m503.txt, line 1 \(M665 L300 R140\): M665 without H"),
        ("M665 H250 R140\n", "without L"),
        ("M665 H250 L300 S200\n", "without R"),
        ("M665 H250 L300 R14O\n", "M665 R14O is not a number"),
        (
            "M665 H250 L300 R140\nM666 X0 Y0.1 Z-0.2\n",
            r"line 2 .*M666 Y0.1: Marlin refuses endstop adjustments > 0",
        ),
        ("M665 H250 L300 R140 A0.1:0.2\n", "M665 A has 2 values"),
        ("G20\nM665 H10 L12 R5\n", r"line 1: G20 \(inches\)"),
        ("M665 H250 L300 R140\nM851 Zabc\n", "M851 Zabc is not a number"),
    ],
)
def test_bad_settings_are_named(text: str, match: str) -> None:
    with pytest.raises(PkmcalError, match=match):
        MARLIN.read_settings(text, "m503.txt")


def test_last_occurrence_wins_letter_by_letter() -> None:
    text = "M665 H250 L300 R140 X0.1\nM665 R141 ; a later line changes R only\nM666 Y-0.2\nM666 Y-0.3\n"
    s = MARLIN.read_settings(text, "cfg")
    assert (s["delta_height"], s["diagonal_rod"], s["delta_radius"], s["angle_trim_a"]) == (
        250,
        300,
        141,
        0.1,
    )
    assert (s["endstop_a"], s["endstop_b"]) == (0.0, -0.3)
    assert set(s) == set(SETTING_UNITS) - {"probe_offset_z"}


# ------------------------------------------------------------------------------------------ import
def test_import_m503_and_probe_points() -> None:
    pts = np.array([[0.0, 0.0, 0.05], [90.0, 20.0, -0.1], [-40.0, -80.0, 0.2]])
    opts = ImportOptions(effector_radius=32.0, rod_spacing=50.0, nozzle_offset=25.0, print_radius=110.0)
    imp = MARLIN.import_config(M503, "m503.txt", opts, pts)
    s = {**M503_SETTINGS, "probe_offset_z": -1.5}
    pub = PublishedMarlin(s)
    g = imp.robot.geometry
    assert (g.tower_radius, g.effector_radius, g.print_radius, imp.robot.tool) == (
        172.4,
        32.0,
        110.0,
        (0, 0, -25),
    )
    assert g.rod_length == pytest.approx(300.0 + (0.35 - 0.2 + 0.1) / 3, abs=1e-12)
    table = dict(imp.robot.firmware)
    assert table["name"] == "marlin" and {k: table[k] for k in SETTING_UNITS} == s
    np.testing.assert_allclose(table["q_home_mm"], pub.homed + 25.0, atol=1e-12)
    np.testing.assert_allclose(imp.heights_q, pub.delta_z(pts) + 25.0, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(imp.heights_z, np.zeros(3))
    assert not any("M851" in n for n in imp.notes)
    assert any("angle trims" in n for n in imp.notes)


def test_import_without_m851_says_so() -> None:
    imp = MARLIN.import_config("M665 H250 L300 R140\n", "cfg.gcode", ImportOptions())
    assert any("no M851 line" in n for n in imp.notes)
    assert "probe_offset_z" not in imp.robot.firmware


def test_probe_point_out_of_reach_is_named() -> None:
    with pytest.raises(PkmcalError, match=r"probe point 1 \(x = -500, y = 0 mm\) is out of reach of tower"):
        MARLIN.import_config(M503, "m503.txt", ImportOptions(), np.array([[-500.0, 0.0, 0.0]]))
