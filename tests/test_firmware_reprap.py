"""RepRapFirmware: its published kinematics, export fit, M665 / M666 settings, import, probe points."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pkmcal.errors import PkmcalError
from pkmcal.io.probe_points import read_probe_points
from pkmcal.io.robot_file import load_robot, robot_to_toml
from pkmcal.robots import model_of
from pkmcal.robots.base import Robot
from pkmcal.robots.firmware import ImportOptions
from pkmcal.robots.linear_delta.complete import LinearDeltaGeometry
from pkmcal.robots.linear_delta.firmware.core import carriage, nozzle
from pkmcal.robots.linear_delta.firmware.fit import print_volume_grid
from pkmcal.robots.linear_delta.firmware.reprap import FIT_KEYS, SETTING_UNITS, RepRap

RRF = RepRap()
H = 30.0  # nozzle below the effector's rod joints (mm)
Q_HOME = np.array([521.0, 520.4, 519.7])  # pkmcal joints at the endstops (mm)

#: A printer's RepRapFirmware settings, every correction non-zero (tilt zero: see _printer).
SETTINGS = {
    "diagonal_a": 300.3,
    "diagonal_b": 299.8,
    "diagonal_c": 300.1,
    "delta_radius": 140.4,
    "homed_height": 250.0,
    "print_radius": 120.0,
    "angle_a": 0.2,
    "angle_b": -0.15,
    "angle_c": 0.05,
    "endstop_a": 0.45,
    "endstop_b": -0.1,
    "endstop_c": 0.2,
    "tilt_x": 0.0,
    "tilt_y": 0.0,
}
TILTED = {**SETTINGS, "tilt_x": 0.35, "tilt_y": -0.2}


# ---------------------------------------------------------------------------------------------------
# RepRapFirmware's published kinematics, written from src/Movement/Kinematics/LinearDeltaKinematics.cpp
# (Recalc, Transform, ForwardTransform, M665/M666 in Configure), independently of pkmcal's code.
# ---------------------------------------------------------------------------------------------------
class PublishedRRF:
    def __init__(self, s: dict[str, float]) -> None:
        r = s["delta_radius"]
        cx, cy, cz = (np.radians(s[k]) for k in ("angle_a", "angle_b", "angle_c"))
        self.tx = np.array(
            [-r * np.cos(np.radians(30) + cx), r * np.cos(np.radians(30) - cy), -r * np.sin(cz)]
        )
        self.ty = np.array(
            [-r * np.sin(np.radians(30) + cx), -r * np.sin(np.radians(30) - cy), r * np.cos(cz)]
        )
        self.d2 = np.array([s["diagonal_a"], s["diagonal_b"], s["diagonal_c"]]) ** 2
        e = np.array([s["endstop_a"], s["endstop_b"], s["endstop_c"]])
        self.homed = s["homed_height"] + np.sqrt(self.d2 - r**2) + e  # homedCarriageHeights
        self.xtilt, self.ytilt = s["tilt_x"] * 0.01, s["tilt_y"] * 0.01  # M666 A, B in percent

    def transform(self, p: np.ndarray) -> np.ndarray:
        x, y, z = p[:, 0:1], p[:, 1:2], p[:, 2:3]
        return (
            np.sqrt(self.d2 - (x - self.tx) ** 2 - (y - self.ty) ** 2) + z + x * self.xtilt + y * self.ytilt
        )

    def forward(self, h: np.ndarray) -> np.ndarray:
        tx, ty, d2 = self.tx, self.ty, self.d2
        xbc, xca, xab = tx[2] - tx[1], tx[0] - tx[2], tx[1] - tx[0]
        ybc, yca, yab = ty[2] - ty[1], ty[0] - ty[2], ty[1] - ty[0]
        q = 2 * (xab * ty[2] + xca * ty[1] + xbc * ty[0])
        fa, fb, fc = tx**2 + ty**2
        cka, ckb, ckc = (d2[1] - d2[2]) + (fc - fb), (d2[2] - d2[0]) + (fa - fc), (d2[0] - d2[1]) + (fb - fa)
        ha, hb, hc = h[:, 0], h[:, 1], h[:, 2]
        rr = 2 * (xbc * ha + xca * hb + xab * hc)
        u = 2 * (ybc * ha + yca * hb + yab * hc)
        ka, kb, kc = cka + hc**2 - hb**2, ckb + ha**2 - hc**2, ckc + hb**2 - ha**2
        s = ka * ty[0] + kb * ty[1] + kc * ty[2]
        t = ka * tx[0] + kb * tx[1] + kc * tx[2]
        a = u**2 + rr**2 + q**2
        mhb = q**2 * ha + q * (u * tx[0] - rr * ty[0]) - (rr * t + u * s)
        c = (tx[0] * q - s) ** 2 + (ty[0] * q + t) ** 2 + (ha**2 - d2[0]) * q**2
        z = (mhb - np.sqrt(mhb**2 - a * c)) / a
        x = (u * z + s) / q
        y = -(rr * z + t) / q
        return np.stack([x, y, z - (x * self.xtilt + y * self.ytilt)], axis=1)


def _robot(table: dict[str, object] | None = None) -> Robot:
    g = LinearDeltaGeometry(tcp=(0.0, 0.0, -H))
    fw = {"name": "reprap", "q_home_mm": Q_HOME.tolist()} if table is None else table
    return Robot(kind="linear_delta", geometry=g, tool=g.tcp, firmware=fw)


def _printer(s: dict[str, float], robot: Robot) -> np.ndarray:
    """The classical errors of a printer that moves exactly as RepRapFirmware with settings ``s`` (no
    tilt) believes, on ``robot``'s joints: columns at the firmware's towers, its rods, and the joint
    offset that puts virtual carriage i at ``s_i + h`` when the firmware commands ``s_i``."""
    pub = PublishedRRF(s)
    g = robot.geometry
    dk = np.zeros((3, 4))
    dk[:, 0] = H + pub.homed - Q_HOME
    dk[:, 1] = np.radians([s["angle_a"], s["angle_b"], s["angle_c"]])
    dk[:, 2] = s["delta_radius"] - g.delta_radius
    dk[:, 3] = np.sqrt(pub.d2) - g.rod_length
    return dk.reshape(-1)


def _targets(n: int = 200, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r = 120.0 * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * np.pi, n)
    return np.c_[r * np.cos(a), r * np.sin(a), rng.uniform(0, 150, n)]


# ------------------------------------------------------------------------------------------ kinematics
def test_kinematics_are_the_published_ones() -> None:
    pub = PublishedRRF(TILTED)
    core = RRF.delta(TILTED)
    x = _targets()
    np.testing.assert_allclose(core.homed, pub.homed, rtol=0, atol=1e-12)
    np.testing.assert_allclose(carriage(core, x), pub.transform(x), rtol=0, atol=1e-10)
    s = pub.transform(x)
    np.testing.assert_allclose(nozzle(core, s), pub.forward(s), rtol=0, atol=1e-8)
    np.testing.assert_allclose(pub.forward(s), x, rtol=0, atol=1e-8)  # the published forward inverts


def test_one_rod_length_is_every_towers_and_two_give_the_first_to_the_third() -> None:
    s = RRF.read_settings("M665 L301.5 R140 H250\n", "config.g")
    assert [s[k] for k in ("diagonal_a", "diagonal_b", "diagonal_c")] == [301.5, 301.5, 301.5]
    s = RRF.read_settings("M665 L301.5:300 R140 H250\n", "config.g")
    assert [s[k] for k in ("diagonal_a", "diagonal_b", "diagonal_c")] == [301.5, 300.0, 301.5]


def test_endstop_adjustment_raises_the_endstop_in_firmware_coordinates() -> None:
    robot = _robot()
    x = np.array([[20.0, -10.0, 5.0]])
    q0 = RRF.joints_of(x, SETTINGS, robot)
    q1 = RRF.joints_of(x, {**SETTINGS, "endstop_b": SETTINGS["endstop_b"] + 0.5}, robot)
    np.testing.assert_allclose(q1 - q0, [[0.0, -0.5, 0.0]], atol=1e-12)


def test_nominal_settings_are_pkmcals_nominal_printer() -> None:
    robot = _robot()
    nominal = RRF.nominal_settings(robot)
    assert set(nominal) == set(SETTING_UNITS)
    assert abs(nominal["endstop_a"] + nominal["endstop_b"] + nominal["endstop_c"]) < 1e-12
    x = _targets()
    classical = model_of(robot, "classical")
    np.testing.assert_allclose(
        RRF.joints_of(x, nominal, robot), classical.inverse_joints(x, np.zeros(12)), rtol=0, atol=1e-9
    )
    # Joints at the endstops are q_home: the nozzle the firmware believes there is its homed position.
    np.testing.assert_allclose(RRF.delta(nominal).homed, Q_HOME - H, atol=1e-12)


# ------------------------------------------------------------------------------------------ export
def test_export_reproduces_a_printer_that_follows_the_firmware() -> None:
    robot = _robot()
    dk = _printer(SETTINGS, robot)
    model = model_of(robot, "classical")
    fit = RRF.fit(model, dk, robot)
    assert fit.layout.names == FIT_KEYS
    assert fit.max_mm < 1e-6
    # The firmware's published kinematics with the exported settings move the printer's nozzle to the
    # targets: over the whole print volume, and on targets the fit never saw.
    for x in (print_volume_grid(robot), _targets(300, seed=4)):
        q = PublishedRRF(fit.settings).transform(x) - PublishedRRF(fit.settings).homed + Q_HOME
        np.testing.assert_allclose(model.forward_operational(q, dk), x, rtol=0, atol=1e-6)
    # The same settings, written as the firmware keeps them: endstop adjustments of zero mean.
    e = np.array([SETTINGS["endstop_a"], SETTINGS["endstop_b"], SETTINGS["endstop_c"]])
    want = {**SETTINGS, "homed_height": SETTINGS["homed_height"] + e.mean()}
    want.update(endstop_a=e[0] - e.mean(), endstop_b=e[1] - e.mean(), endstop_c=e[2] - e.mean())
    for k, v in want.items():
        assert fit.settings[k] == pytest.approx(v, abs=1e-7), k
    np.testing.assert_allclose(fit.values[7:10], [want[k] for k in ("endstop_a", "endstop_b", "endstop_c")])
    assert any("zero mean" in n for n in fit.notes)


def test_normalised_endstops_keep_the_motion() -> None:
    n = RRF.normalised(SETTINGS)
    assert abs(n["endstop_a"] + n["endstop_b"] + n["endstop_c"]) < 1e-12
    np.testing.assert_allclose(RRF.delta(n).homed, RRF.delta(SETTINGS).homed, atol=1e-12)


# ------------------------------------------------------------------------------------------ settings
CONFIG = """; Configuration file for Duet (firmware version 3)
M550 P"Kossel"                        ; set printer name
M665 L300.000 R140.000 H245.000 B120.0 ; first guess, replaced below
M92 X80.00 Y80.00 Z80.00 E420.00      ; steps per mm
G28 ; never mind
m665 l300.3:299.8:300.1 r140.4 h250 ; lower case letters, as the firmware accepts them
M665 X0.2 Y-0.15 Z0.05               ; tower angle corrections only: L R H B stay
M666 X0.45 Y-0.1 Z0.2 A0.35 B-0.2     ; endstops, tilt (percent)
"""


def test_read_settings_of_a_config_applies_lines_in_order() -> None:
    s = RRF.read_settings(CONFIG, "config.g")
    assert s == TILTED


def test_format_then_read_round_trips() -> None:
    text = RRF.format(TILTED)
    lines = text.splitlines()
    assert lines[0].startswith("M665 L300.30000:299.80000:300.10000 R140.40000 H250.00000 B120.00000 X")
    assert lines[1] == "M666 X0.45000 Y-0.10000 Z0.20000 A0.35000 B-0.20000"
    s = RRF.read_settings(text, "export")
    assert s == TILTED
    odd = {k: v + 1.23456789e-4 for k, v in TILTED.items()}
    back = RRF.read_settings(RRF.format(odd), "export")
    assert set(back) == set(odd)
    for k in odd:
        assert back[k] == pytest.approx(odd[k], abs=5e-6), k
    assert RRF.format(back) == RRF.format(odd)


def test_print_radius_is_optional() -> None:
    s = RRF.read_settings("M665 L300 R140 H250\n", "config.g")
    assert "print_radius" not in s
    assert "B" not in RRF.format(s).splitlines()[0]


def test_export_text_shows_the_settings_before() -> None:
    robot = _robot({"name": "reprap", "q_home_mm": Q_HOME.tolist(), **SETTINGS})
    text = RRF.export_text(TILTED, robot)
    assert text.startswith(RRF.format(TILTED))
    assert "; before: " + RRF.format(SETTINGS).splitlines()[1] in text.splitlines()


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("M92 X80\nG28\n", "no M665 line"),
        ("M665 R140 H250 ; no rods\n", r"config.g, line 1 \(M665 R140 H250\): M665 without L"),
        ("M665 L300 H250\nM666 X0\n", "M665 without R"),
        ("M665 L300 R140\n", "without H"),
        ("M665 L300 R18O H250\n", r"line 1 .*M665 R18O is not a number"),
        ("M665 L300 R H250\n", "M665 R has no value"),
        ("M665 L300R140 H250\n", "separate the parameters with spaces"),
        ("M665 L300 R{global.r} H250\n", "not expressions"),
        ("M665 L300:300:300:300 R140 H250\n", "three towers"),
        ("M665 L300 R140:141 H250\n", "M665 R has 2 values, at most 1 expected"),
        ("M665 L300 R140 H250 L301\n", "gives L twice"),
        ("M665 L300 R140 H250\nM666 X0.1 Ynan\n", "M666 Ynan is not a number"),
        ("M665 L300 R1e9 H250\n", "not a plausible value"),
    ],
)
def test_bad_settings_are_named(text: str, match: str) -> None:
    with pytest.raises(PkmcalError, match=match):
        RRF.read_settings(text, "config.g")


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"delta_radius": -1.0}, "must be positive"),
        ({"diagonal_b": 100.0}, "diagonal rod of tower B"),
        ({"tilt_x": "0.1"}, "tilt_x must be a finite number"),
        ({"angle_q": 0.0}, "unknown RepRapFirmware setting"),
    ],
)
def test_bad_settings_values_are_named(change: dict[str, object], match: str) -> None:
    with pytest.raises(PkmcalError, match=match):
        RRF.delta({**SETTINGS, **change})


def test_missing_setting_is_named() -> None:
    s = dict(SETTINGS)
    del s["endstop_c"]
    with pytest.raises(PkmcalError, match="lack endstop_c"):
        RRF.delta(s)


# ------------------------------------------------------------------------------------------ import
def _probe_csv(tmp_path: Path, points: np.ndarray, text: str | None = None) -> Path:
    p = tmp_path / "probe.csv"
    body = "x,y,z\n" + "".join(f"{a:.17g},{b:.17g},{c:.17g}\n" for a, b, c in points)
    p.write_text(body if text is None else text, encoding="utf-8")
    return p


def test_import_config_and_probe_points(tmp_path: Path) -> None:
    pts = np.array([[0.0, 0.0, 0.12], [100.0, 0.0, -0.05], [-50.0, 86.6, 0.3], [-50.0, -86.6, 0.01]])
    points = read_probe_points(_probe_csv(tmp_path, pts))
    opts = ImportOptions(effector_radius=35.0, rod_spacing=46.0, nozzle_offset=H, trigger_height=0.7)
    imp = RRF.import_config(CONFIG, "config.g", opts, points)
    g = imp.robot.geometry
    assert (g.tower_radius, g.effector_radius, g.rod_spacing, g.print_radius) == (175.4, 35.0, 46.0, 120.0)
    assert g.rod_length == pytest.approx((300.3 + 299.8 + 300.1) / 3, abs=1e-12)
    assert imp.robot.tool == (0.0, 0.0, -H) and imp.robot.kind == "linear_delta"
    pub = PublishedRRF(TILTED)
    table = dict(imp.robot.firmware)
    assert table["name"] == "reprap"
    np.testing.assert_allclose(table["q_home_mm"], pub.homed + H, atol=1e-12)
    assert {k: table[k] for k in SETTING_UNITS} == TILTED
    # The joints are the firmware's own inverse of the reported nozzle, virtual rods meeting h below.
    np.testing.assert_allclose(imp.heights_q, pub.transform(pts) + H, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(imp.heights_z, np.full(4, 0.7))
    assert imp.height_labels == ("1", "2", "3", "4")
    assert any("rods differ" in n for n in imp.notes) and any("bed tilt" in n for n in imp.notes)
    # The robot file round-trips, its [firmware] table ties the same joints.
    path = tmp_path / "robot.toml"
    path.write_text(robot_to_toml(imp.robot), encoding="utf-8")
    again = load_robot(path)
    np.testing.assert_allclose(RRF.joints_of(pts, TILTED, again), imp.heights_q, rtol=0, atol=1e-10)
    np.testing.assert_allclose(RRF.reference(again).q_home, pub.homed + H, atol=1e-12)


def test_import_defaults_are_named_and_heights_need_points() -> None:
    imp = RRF.import_config("M665 L300 R140 H250\n", "config-override.g", ImportOptions())
    g = imp.robot.geometry
    default = LinearDeltaGeometry()
    assert (g.effector_radius, g.rod_spacing, g.print_radius) == (
        default.effector_radius,
        default.rod_spacing,
        default.print_radius,
    )
    assert imp.robot.tool == default.tcp
    text = " ".join(imp.notes)
    for what in ("effector radius", "rod spacing", "nozzle offset", "print radius", "no probe points"):
        assert what in text
    assert imp.heights_q.shape == (0, 3) and imp.heights_z.shape == (0,)


def test_probe_point_out_of_reach_is_named() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 450.0, 0.0]])
    with pytest.raises(PkmcalError, match=r"probe point 2 \(x = 0, y = 450 mm\) is out of reach of tower"):
        RRF.import_config(CONFIG, "config.g", ImportOptions(), pts)


def test_probe_points_outside_the_print_radius_are_noted() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 125.0, 0.0]])
    imp = RRF.import_config(CONFIG, "config.g", ImportOptions(), pts)
    assert any("probe point(s) 2 lie outside the print radius" in n for n in imp.notes)


def test_import_of_a_printer_the_geometry_refuses_names_the_file() -> None:
    with pytest.raises(PkmcalError, match=r"config\.g: the printer of these settings"):
        RRF.import_config("M665 L250 R140 B130 H250\n", "config.g", ImportOptions())


# ------------------------------------------------------------------------------------------ probe file
def test_probe_points_file_rules(tmp_path: Path) -> None:
    p = tmp_path / "p.csv"
    p.write_bytes(b"\xef\xbb\xbfx,y,z,label\r\n1,2,0.1,a\r\n-3,4.5,-0.02,b\r\n")
    np.testing.assert_array_equal(read_probe_points(p), [[1, 2, 0.1], [-3, 4.5, -0.02]])
    p.write_text("x;y;z\n1;2;3\n", encoding="utf-8")
    with pytest.raises(PkmcalError, match="';' as separator"):
        read_probe_points(p)
    p.write_text("x,y,z\n1,2,0\n1,abc,0\n", encoding="utf-8")
    with pytest.raises(PkmcalError, match=r"p.csv, row 3, column y: 'abc' is not a number"):
        read_probe_points(p)
    p.write_text("x,y\n1,2\n", encoding="utf-8")
    with pytest.raises(PkmcalError, match="missing: z"):
        read_probe_points(p)
    p.write_text("x,y,z\n", encoding="utf-8")
    with pytest.raises(PkmcalError, match="no data rows"):
        read_probe_points(p)


def test_line_numbers_checksums_and_other_codes_are_read_as_the_firmware_does() -> None:
    text = "N10 M665 L300 R140 H250*71\nM6650 L1 ; another code\nM66 X1\nG1 X5 Y5 ; a move\nM666 X-0.1*12\n"
    s = RRF.read_settings(text, "config.g")
    assert (s["diagonal_a"], s["delta_radius"], s["homed_height"], s["endstop_a"]) == (300, 140, 250, -0.1)
    # A terminal's report prefixes are not RepRapFirmware configuration text.
    with pytest.raises(PkmcalError, match="no M665 line"):
        RRF.read_settings("echo: M665 L300 R140 H250\n", "config.g")
