"""One Monte-Carlo draw (issue 13): the input readers, determinism, the strategies, the effects, the lean
identification against ``identify``, failures, and the predicted floor."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from pkmcal.errors import PkmcalError
from pkmcal.identification.workflow import Validation, identify
from pkmcal.io.robot_file import load_robot
from pkmcal.montecarlo import draw as mc
from pkmcal.montecarlo import fastfit
from pkmcal.montecarlo.effects import (
    GRAVITY,
    Effects,
    ball_offsets,
    load_effects,
    payload_wrench,
    rod_tensions,
)
from pkmcal.montecarlo.instrument import Instrument, load_instrument
from pkmcal.montecarlo.tolerances import load_tolerances
from pkmcal.robots import as_model
from pkmcal.robots.base import Robot
from pkmcal.simulation import random_errors, simulate_measurements

ROOT = Path(__file__).resolve().parents[1]
IRB = ROOT / "examples" / "irb360.toml"
PRINTER = ROOT / "examples" / "kit_printer.toml"


@pytest.fixture(scope="module")
def rotary() -> Robot:
    return load_robot(IRB)


@pytest.fixture(scope="module")
def printer() -> Robot:
    return load_robot(PRINTER)


def plan(robot: Robot, n: int = 30, seed: int = 5) -> np.ndarray:
    return as_model(robot).workspace_joints(n, np.random.default_rng(seed))


@pytest.fixture(scope="module")
def small_setup(rotary: Robot) -> mc.StudySetup:
    return mc.build_setup(rotary, plan(rotary), tools=[(0.0, 0.0, -200.0)], region_poses=15)


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


# ------------------------------------------------------------------------------------------- readers
@pytest.mark.parametrize(
    ("text", "words"),
    [
        (
            '[groups.rods]\nmatch = "l*"\ndistribution = "gauss"\nsize = 0.1\n',
            ["groups.rods.distribution", "gauss"],
        ),
        (
            '[groups.rods]\nmatch = "l*"\ndistribution = "normal"\nsize = -1\n',
            ["groups.rods.size", ">= 0", "-1"],
        ),
        (
            '[groups.rods]\nmatch = "l*"\ndistribution = "normal"\nsize = "big"\n',
            ["groups.rods.size", "'big'"],
        ),
        ('[groups.rods]\nmatch = []\ndistribution = "normal"\nsize = 1\n', ["groups.rods.match"]),
        ('[groups.rods]\ndistribution = "normal"\nsize = 1\n', ["groups.rods", "match"]),
        ('[groups.rods]\nmatch = "l*"\nsize = 1\n', ["groups.rods", "distribution"]),
        (
            '[groups.rods]\nmatch = "l*"\ndistribution = "normal"\nsize = 1\nwidth = 2\n',
            ["width", "groups.rods"],
        ),
        ("[default]\nmm = -0.3\n", ["default.mm", "-0.3"]),
        ("[tolerance]\n", ["tolerance", "top level"]),
        ("not toml [", ["not valid TOML"]),
    ],
)
def test_tolerance_file_errors_name_key_and_value(tmp_path: Path, text: str, words: list[str]) -> None:
    p = write(tmp_path, "tol.toml", text)
    with pytest.raises(PkmcalError) as err:
        load_tolerances(p)
    for w in [str(p), *words]:
        assert w in str(err.value)


def test_tolerance_patterns_checked_against_the_robot(tmp_path: Path, rotary: Robot) -> None:
    layout = as_model(rotary).layout
    none = load_tolerances(
        write(tmp_path, "a.toml", '[groups.x]\nmatch = "q*"\ndistribution = "normal"\nsize = 1\n')
    )
    with pytest.raises(PkmcalError, match=r"groups\.x\.match: pattern 'q\*' matches no parameter"):
        none.resolve(layout)
    two = load_tolerances(
        write(
            tmp_path,
            "b.toml",
            '[groups.x]\nmatch = "l1*"\ndistribution = "normal"\nsize = 1\n'
            '[groups.y]\nmatch = ["l11", "l2*"]\ndistribution = "uniform"\nsize = 1\n',
        )
    )
    with pytest.raises(PkmcalError, match="'l11' is matched by two groups, 'x' and 'y'"):
        two.resolve(layout)
    mixed = load_tolerances(
        write(
            tmp_path, "c.toml", '[groups.x]\nmatch = ["l11", "beta1_x"]\ndistribution = "normal"\nsize = 1\n'
        )
    )
    with pytest.raises(PkmcalError, match="different units"):
        mixed.resolve(layout)


def test_default_tolerances_are_those_of_simulate(printer: Robot) -> None:
    layout = as_model(printer).layout
    res = load_tolerances(None).resolve(layout)
    want = {"mm": 0.3, "rad": math.radians(0.03), "1": 1e-4}
    assert np.allclose(res.std, [want[u] for u in layout.units], rtol=1e-15)
    assert not res.uniform.any()
    assert res.group_names == ("default (mm)", "default (deg)", "default (1)")


def test_example_tolerances_draw_their_distributions(rotary: Robot) -> None:
    layout = as_model(rotary).layout
    res = load_tolerances(ROOT / "examples" / "tolerances.toml").resolve(layout)
    rng = np.random.default_rng(3)
    dk = np.array([res.draw(rng) for _ in range(4000)])
    rods = [layout.index(f"l{i}{j}") for i in (1, 2, 3) for j in (1, 2)]
    assert np.all(np.abs(dk[:, rods]) <= 0.05) and np.abs(dk[:, rods]).max() > 0.049  # uniform +-0.05 mm
    beta = [j for j, n in enumerate(layout.names) if n.startswith("beta")]
    assert np.std(dk[:, beta]) == pytest.approx(math.radians(0.05), rel=0.03)  # normal 0.05 deg
    assert np.std(dk[:, rods]) == pytest.approx(0.05 / math.sqrt(3), rel=0.03)
    s = res.samples(dk[0])
    assert s["tolerance:rod_lengths"] == pytest.approx(float(np.sqrt(np.mean(dk[0, rods] ** 2))))
    assert s["tolerance:joint_offsets"] == pytest.approx(
        float(np.sqrt(np.mean(np.degrees(dk[0, beta]) ** 2)))
    )


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("[tracker]\nmpe_a_um = -15\n", ["tracker.mpe_a_um", ">= 0", "-15"]),
        ("[tracker]\ncoverage_factor = 0\n", ["tracker.coverage_factor", "> 0"]),
        ("[tracker]\nposition_mm = [1, 2]\n", ["tracker.position_mm", "3 finite numbers"]),
        ("[tracker]\nmpe_a_um = 0\nmpe_b_um_per_m = 0\n", ["MPE must be > 0"]),
        ("[tracker]\nmpe_c = 1\n", ["mpe_c", "[tracker]"]),
        ("[probe]\nrepeatability_um = true\n", ["probe.repeatability_um", "True"]),
    ],
)
def test_instrument_file_errors(tmp_path: Path, text: str, words: list[str]) -> None:
    p = write(tmp_path, "tracker.toml", text)
    with pytest.raises(PkmcalError) as err:
        load_instrument(p)
    for w in [str(p), *words]:
        assert w in str(err.value)


def test_instrument_noise_grows_with_distance() -> None:
    inst = load_instrument(ROOT / "examples" / "tracker.toml")
    tracker = np.array(inst.tracker_mm)
    pts = tracker + np.array([[1000.0, 0, 0], [0, 3000.0, 0]])
    # MPE = 15 um + 6 um/m, k = 2: 10.5 um at 1 m, 16.5 um at 3 m.
    assert np.allclose(inst.position_sigma_mm(pts, tracker), [0.0105, 0.0165], rtol=1e-12)
    assert Instrument().tracker_position(np.zeros((2, 3))) == pytest.approx([2000.0, 0.0, 0.0])


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("[play]\nradius_mm = -0.01\n", ["play.radius_mm", "-0.01"]),
        ("[sag]\npayload_kg = nan\n", ["sag.payload_kg", "nan"]),
        ("[temperature]\ndelta = 5\n", ["delta", "[temperature]"]),
        ("[wind]\n", ["wind"]),
    ],
)
def test_effects_file_errors(tmp_path: Path, text: str, words: list[str]) -> None:
    p = write(tmp_path, "effects.toml", text)
    with pytest.raises(PkmcalError) as err:
        load_effects(p)
    for w in [str(p), *words]:
        assert w in str(err.value)


def test_effects_are_off_by_default_and_named_when_on(tmp_path: Path) -> None:
    assert load_effects(None).active == ()
    e = load_effects(
        write(
            tmp_path,
            "e.toml",
            "[play]\nradius_mm = 0.01\n[temperature]\ndelta_k = 3\n"
            "[sag]\ncompliance_mm_per_n = 1e-4\npayload_kg = 2\n",
        )
    )
    assert e.active == ("play", "temperature", "sag")
    assert e.scale == pytest.approx(1 + 3 * 11.5e-6)


def test_ball_offsets_fill_the_ball_uniformly() -> None:
    v = ball_offsets(np.random.default_rng(0), 20000, 0.02)
    r = np.linalg.norm(v, axis=1)
    assert r.max() <= 0.02
    # Uniform in a ball: P(r < a R) = a^3, mean r = 3R/4.
    assert np.mean(r < 0.01) == pytest.approx(0.125, abs=0.01)
    assert r.mean() == pytest.approx(0.015, rel=0.01)
    assert np.abs(v.mean(axis=0)).max() < 3e-4


# ------------------------------------------------------------------------------------------- statics
def _rotary_rods(robot: Robot, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rod ends A, B (6, 3) and the TCP at joints q of the nominal rotary Delta (docs/conventions.md)."""
    g = robot.geometry
    sol = as_model(robot).forward_pose(q[None, :])
    C, R = sol.tcp[0], sol.R[0]
    Op = C - R @ robot.tool_vector
    A, B = [], []
    for i, th in enumerate(np.radians([60.0, 180.0, 300.0])):
        u = np.array([math.cos(th), math.sin(th), 0.0])
        v = np.array([-math.sin(th), math.cos(th), 0.0])
        for s in (-1.0, 1.0):
            d = s * g.rod_spacing / 2
            A.append(
                g.base_radius * v
                + d * u
                + g.arm_length * (math.cos(q[i]) * v + math.sin(q[i]) * np.array([0, 0, 1.0]))
            )
            B.append(Op + R @ (g.platform_radius * v + d * u))
    return np.array(A), np.array(B), C


def test_rod_tensions_at_the_symmetric_pose_share_the_weight(rotary: Robot) -> None:
    model = as_model(rotary)
    q0 = np.zeros((1, 3))
    A, B, _ = _rotary_rods(rotary, q0[0])
    g = rotary.geometry
    assert np.allclose(np.linalg.norm(B - A, axis=1), g.rod_length, atol=1e-8)
    W = payload_wrench(model, q0, rotary.tool_vector, 2.0)
    T = rod_tensions(model, q0, W)
    depth = math.sqrt(g.rod_length**2 - (g.base_radius + g.arm_length - g.platform_radius) ** 2)
    # Six equal tensions whose vertical parts carry m g: T = m g L_B / (6 depth).
    assert np.allclose(T, 2.0 * GRAVITY * g.rod_length / (6 * depth), rtol=1e-9)


def test_rod_tensions_balance_the_plate_at_any_pose(rotary: Robot) -> None:
    """Virtual work (S_l^T W) against the plate's equilibrium from the rod directions."""
    model = as_model(rotary)
    q = np.array([[-0.3, 0.2, 0.5]])
    A, B, C = _rotary_rods(rotary, q[0])
    assert np.allclose(np.linalg.norm(B - A, axis=1), rotary.geometry.rod_length, atol=1e-8)
    tool = np.array([30.0, -20.0, -150.0])  # payload off the measured TCP: a moment too
    W = payload_wrench(model, q, tool, 3.0)[0]
    n = (B - A) / np.linalg.norm(B - A, axis=1)[:, None]
    # The rods pull the plate towards A with their tensions: sum(-T n) + F = 0, sum((B - C) x -T n) + M = 0.
    G = np.vstack([n.T, np.cross(B - C, n).T])
    T_direct = np.linalg.solve(G, W)
    T = rod_tensions(model, q, W[None, :])[0]
    assert np.allclose(T, T_direct, rtol=1e-7, atol=1e-9)
    assert T.sum() > 0  # off the axis some rods may push, but the plate hangs


def test_sag_needs_rods(rotary: Robot) -> None:
    with pytest.raises(PkmcalError, match="rod length errors"):
        rod_tensions(as_model(rotary, "classical"), np.zeros((1, 3)), np.zeros((1, 6)))


# ------------------------------------------------------------------------------------ draws and setups
def test_same_draw_same_result_in_any_batch(small_setup: mc.StudySetup) -> None:
    both = mc.run_draws(small_setup, 42, [3, 8])
    alone = mc.run_draws(small_setup, 42, [8]) + mc.run_draws(small_setup, 42, [3])
    assert both[0] == alone[1] and both[1] == alone[0]  # bit for bit: dicts of floats compared exactly
    assert both[0].index == 3 and both[0].tcp_rms_mm != both[1].tcp_rms_mm


def test_strategies_rank_as_expected_on_the_rotary_delta(small_setup: mc.StudySetup) -> None:
    res = mc.run_draws(small_setup, 1, range(3))
    for d in res:
        assert d.failures == {}
        assert set(d.tcp_rms_mm) == set(mc.STRATEGIES) == set(d.tcp_max_mm)
        r = d.tcp_rms_mm
        assert r["nonlinear"] < r["first-order"] < r["classical"] < r["none"]
        assert r["nonlinear"] < 0.03  # the noise floor: about 0.01 mm
        assert all(d.tcp_max_mm[s] >= r[s] for s in r)
        assert tuple(d.samples) == small_setup.sample_names


def test_strategies_on_the_linear_delta(printer: Robot) -> None:
    setup = mc.build_setup(printer, plan(printer), region_poses=15)
    d = mc.run_draws(setup, 2, [0])[0]
    assert d.failures == {}
    r = d.tcp_rms_mm
    assert r["nonlinear"] < 0.03
    assert r["nonlinear"] < r["first-order"] < r["none"]
    assert r["classical"] < r["none"]
    assert "tolerance:default (1)" in d.samples  # the joint scales


def test_no_effect_means_the_measured_tool_is_the_target(small_setup: mc.StudySetup, rotary: Robot) -> None:
    """The strategy none with zero tolerances reaches every target exactly."""
    exact = dataclasses.replace(load_tolerances(None), default_sizes={"mm": 0.0, "rad": 0.0, "1": 0.0})
    setup = mc.build_setup(rotary, plan(rotary), tolerances=exact, strategies=["none"], region_poses=10)
    d = mc.run_draws(setup, 0, [0])[0]
    assert d.tcp_max_mm["none"] < 1e-9


@pytest.mark.parametrize(
    ("effects", "at_least_mm"),
    [
        (Effects(play_mm=0.05), 0.01),
        (Effects(delta_t_k=10.0, expansion_per_k=11.5e-6), 0.05),
        (Effects(compliance_mm_per_n=5e-3, payload_kg=6.0), 0.01),
    ],
)
def test_each_effect_moves_the_error_up(rotary: Robot, effects: Effects, at_least_mm: float) -> None:
    q = plan(rotary)
    kwargs = {"strategies": ["nonlinear"], "region_poses": 15}
    plain = mc.build_setup(rotary, q, **kwargs)  # type: ignore[arg-type]
    with_effect = mc.build_setup(rotary, q, effects=effects, **kwargs)  # type: ignore[arg-type]
    a = mc.run_draws(plain, 5, [0, 1])
    b = mc.run_draws(with_effect, 5, [0, 1])
    for x, y in zip(a, b, strict=True):
        assert y.tcp_rms_mm["nonlinear"] > x.tcp_rms_mm["nonlinear"] + at_least_mm
        # The same robot drawn (the effect's random numbers come after the tolerances' and the noise's).
        assert {k: v for k, v in y.samples.items() if k.startswith("tolerance:")} == x.samples
    if "temperature" in effects.active:
        # Every reached point scales by s about the base origin: the error is about (s - 1) |x|.
        lever = np.linalg.norm(with_effect.targets, axis=-1)
        expect = (effects.scale - 1) * float(np.sqrt(np.mean(lever**2)))
        assert b[0].tcp_rms_mm["nonlinear"] == pytest.approx(expect, rel=0.1)
    if "play" in effects.active:
        assert 0 < b[0].samples[mc.PLAY_SAMPLE] <= 0.05


def test_sag_identified_away_when_the_payload_does_not_change(rotary: Robot) -> None:
    q = plan(rotary)
    kwargs = {"strategies": ["nonlinear"], "region_poses": 15}
    changed = mc.build_setup(rotary, q, effects=Effects(compliance_mm_per_n=5e-3, payload_kg=6.0), **kwargs)  # type: ignore[arg-type]
    same = mc.build_setup(
        rotary,
        q,
        effects=Effects(compliance_mm_per_n=5e-3, payload_kg=6.0, calibration_payload_kg=6.0),
        **kwargs,  # type: ignore[arg-type]
    )
    a = mc.run_draws(changed, 9, [0])[0].tcp_rms_mm["nonlinear"]
    b = mc.run_draws(same, 9, [0])[0].tcp_rms_mm["nonlinear"]
    assert b < 0.5 * a


def test_failures_are_recorded_not_raised(
    rotary: Robot, monkeypatch: pytest.MonkeyPatch, small_setup: mc.StudySetup
) -> None:
    # A robot so far off that the plan cannot be measured: every strategy fails, with the reason.
    wild = dataclasses.replace(load_tolerances(None), default_sizes={"mm": 300.0, "rad": 20.0, "1": 0.0})
    setup = mc.build_setup(rotary, plan(rotary), tolerances=wild, region_poses=5)
    res = mc.run_draws(setup, 0, range(3))
    failed = [d for d in res if d.failures]
    assert failed, "300 mm errors should break the robot"
    assert any("cannot be measured at the plan" in r for d in failed for r in d.failures.values())
    for d in failed:
        assert set(d.failures) == set(mc.STRATEGIES) - set(d.tcp_rms_mm)
        assert all(v for v in d.failures.values())

    # One strategy failing leaves the others.
    def no_convergence(*args: object, **kwargs: object) -> np.ndarray:
        raise PkmcalError("nonlinear identification did not converge: test")

    monkeypatch.setattr(fastfit, "nonlinear", no_convergence)
    d = mc.run_draws(small_setup, 0, [0])[0]
    reason = "nonlinear identification did not converge: test"
    assert d.failures == {"classical": reason, "nonlinear": reason}  # both fit nonlinearly
    assert set(d.tcp_rms_mm) == {"none", "first-order"}


def test_setup_refuses_what_does_not_apply(rotary: Robot) -> None:
    from pkmcal.robots.planar import PlanarGeometry, PlanarModel

    q = plan(rotary)
    with pytest.raises(PkmcalError, match="planar"):
        mc.build_setup(PlanarModel(PlanarGeometry(), 100.0), q)  # type: ignore[arg-type]
    with pytest.raises(PkmcalError, match="strategies must be among"):
        mc.build_setup(rotary, q, strategies=["improved"])
    with pytest.raises(PkmcalError, match="measure must be one of"):
        mc.build_setup(rotary, q, measure="targets")
    with pytest.raises(PkmcalError, match=r"shape \(N, 3\)"):
        mc.build_setup(rotary, q[:, :2])
    with pytest.raises(PkmcalError, match="too few measurements"):
        mc.build_setup(rotary, q[:5])


def test_setup_describes_its_inputs(small_setup: mc.StudySetup) -> None:
    import json

    d = json.loads(json.dumps(small_setup.describe(), allow_nan=False))
    assert d["strategies"] == list(mc.STRATEGIES)
    assert d["identification"]["complete"]["base"][0] == "bp11_x"
    assert len(d["identification"]["complete"]["base"]) == 42
    assert d["instrument"]["pose_sigma_mm"]["min"] > 0.0075  # 15 um + 6 um/m at >= 0 m, k = 2
    assert d["sample_names"] == list(small_setup.sample_names)


# --------------------------------------------------------------------------- lean fit against identify
def test_lean_fit_matches_identify(rotary: Robot) -> None:
    model = as_model(rotary)
    rng = np.random.default_rng(11)
    q = model.workspace_joints(40, rng)
    dk = random_errors(model.layout, 0.3, 0.03, rng)
    meas = simulate_measurements(rotary, dk, q, 0.01, 0.002, rng)
    none = Validation.parse("none")
    spec = fastfit.structural_base(rotary, q, "complete", True, 0.01, math.radians(0.002))
    prob = fastfit.problem_of(rotary, spec, meas)
    first = fastfit.first_order(prob, spec)
    ref_first = identify(rotary, meas, method="first-order", validation=none).dk
    assert np.linalg.norm(first - ref_first) <= 1e-12 * np.linalg.norm(ref_first)
    ref = identify(rotary, meas, validation=none).dk
    same = fastfit.nonlinear_as_identify(prob, first)
    assert np.linalg.norm(same - ref) <= 1e-8 * np.linalg.norm(ref)
    # The fast fit on the nominal base: another choice among equivalent parameters, the same robot: the
    # TCP it predicts at other poses agrees to far below the noise.
    lean = fastfit.nonlinear(prob, spec, first)
    q_other = model.workspace_joints(50, np.random.default_rng(4))
    for tool in ((0.0, 0.0, -100.0), (0.0, 0.0, -300.0)):
        m = as_model(rotary.with_tool(tool))
        assert np.abs(m.forward_operational(q_other, lean) - m.forward_operational(q_other, ref)).max() < 1e-4


def test_free_set_identify_gives_the_same_errors(rotary: Robot) -> None:
    q = plan(rotary)
    a = mc.build_setup(rotary, q, strategies=["nonlinear"], region_poses=10)
    b = mc.build_setup(rotary, q, strategies=["nonlinear"], region_poses=10, free_set="identify")
    x, y = mc.run_draws(a, 3, [0])[0], mc.run_draws(b, 3, [0])[0]
    assert y.tcp_rms_mm["nonlinear"] == pytest.approx(x.tcp_rms_mm["nonlinear"], rel=1e-2)


# ------------------------------------------------------------------------------------- predicted floor
def _floor_ratio(robot: Robot, draws: int, n_plan: int) -> tuple[float, np.ndarray]:
    setup = mc.build_setup(robot, plan(robot, n_plan), strategies=["nonlinear"], region_poses=30)
    floor = mc.predicted_floor(setup)
    rms = np.array([d.tcp_rms_mm["nonlinear"] for d in mc.run_draws(setup, 17, range(draws))])
    return float(np.median(rms) / floor["tcp_rms_mm"]), rms / floor["tcp_rms_mm"]


def test_floor_small(rotary: Robot) -> None:
    """8 draws: the per-draw RMS spreads by about 17 % (CV), the median of 8 by about 7 %, so the band is
    about 2.5 of its standard deviations; the benchmark below checks 10 % with 200 draws."""
    ratio, _ = _floor_ratio(rotary, 8, 30)
    assert 0.8 < ratio < 1.18


@pytest.mark.benchmark
@pytest.mark.parametrize("path", [IRB, PRINTER])
def test_floor_agrees_within_ten_percent(path: Path) -> None:
    ratio, per_draw = _floor_ratio(load_robot(path), 200, 60)
    p5, p95 = np.percentile(per_draw, [5, 95])
    cv = per_draw.std(ddof=1) / per_draw.mean()
    print(
        f"\n{path.name}: 200 draws, 60 full poses, nonlinear: median RMS / floor {ratio:.3f}, pooled "
        f"{np.sqrt(np.mean(per_draw**2)):.3f}, 5-95 % {p5:.2f}-{p95:.2f}, CV {cv:.1%}"
    )
    assert 0.9 < ratio < 1.1, (ratio, p5, p95)


@pytest.mark.benchmark
def test_draw_speed(rotary: Robot) -> None:
    """Seconds per draw per strategy, rotary Delta, 60 full poses, 100 region poses, one tool."""
    import time

    q = plan(rotary, 60)
    times = {}
    for strategy in (*mc.STRATEGIES, "all"):
        chosen = list(mc.STRATEGIES) if strategy == "all" else [strategy]
        setup = mc.build_setup(rotary, q, strategies=chosen, region_poses=100)
        mc.run_draws(setup, 0, [0])  # compiled kernels loaded
        t0 = time.perf_counter()
        res = mc.run_draws(setup, 0, range(1, 11))
        times[strategy] = (time.perf_counter() - t0) / 10
        assert not any(d.failures for d in res)
    print("\nseconds per draw: " + ", ".join(f"{k} {v:.3f}" for k, v in times.items()))
    assert times["nonlinear"] < 0.6  # the 0.2 s on a machine 3 times faster than this one


def test_floor_with_one_sigma_is_the_planners(rotary: Robot) -> None:
    """Uniform noise (b = 0): the floor is pkmcal.planning.criteria.evaluate's prediction."""
    from pkmcal.planning.criteria import Measured, evaluate, information_base, make_region, observation_blocks

    q = plan(rotary)
    inst = Instrument(mpe_a_mm=0.02, mpe_b_mm_per_m=0.0)
    setup = mc.build_setup(
        rotary, q, instrument=inst, strategies=["nonlinear"], tools=[(0, 0, -250.0)], region_poses=20
    )
    floor = mc.predicted_floor(setup)
    model = as_model(rotary)
    blocks = observation_blocks(model, q, Measured("full", 0.01, inst.angle_sigma_rad))
    basis = information_base(blocks, model.layout)
    assert basis.base == setup.complete_fit.base  # type: ignore[union-attr]
    region = make_region(model, setup.region_q, setup.tools, basis)
    quality = evaluate(basis.scaled(blocks), region)
    assert floor["tcp_rms_mm"] == pytest.approx(quality.tcp_rms_mm, rel=1e-6)
    assert floor["tcp_max_mm"] == pytest.approx(quality.tcp_max_mm, rel=1e-6)


def test_heights_identify_the_endstops(printer: Robot, tmp_path: Path) -> None:
    """A probe on the bed sees the endstop offsets: with only those drawn and a near-perfect probe, the
    classical model (which has them) recovers the printer everywhere. The complete model from heights on
    one plane absorbs them into combinations that hold on the bed only: its floor says so (unseen)."""
    tol = load_tolerances(
        write(
            tmp_path,
            "o.toml",
            "[default]\nmm = 0\ndeg = 0\nratio = 0\n"
            '[groups.endstops]\nmatch = "o*"\ndistribution = "normal"\nsize = 0.3\n',
        )
    )
    setup = mc.build_setup(
        printer,
        plan(printer, 40),
        tolerances=tol,
        instrument=Instrument(probe_sigma_mm=1e-4),
        measure="heights",
        surface_mm=0.0,
        region_poses=15,
    )
    assert setup.surface_mm == 0.0 and setup.surface_points is not None
    assert np.allclose(as_model(printer).forward_operational(setup.plan_q)[:, 2], 0.0, atol=1e-9)
    d = mc.run_draws(setup, 4, [0])[0]
    assert d.failures == {}
    assert d.tcp_rms_mm["none"] > 0.05
    assert d.tcp_max_mm["classical"] < 0.01
    floor = mc.predicted_floor(setup)
    assert floor["unseen_rms_mm"] > 0.1  # the endstops' part the bed's heights cannot place in 3D
    assert d.tcp_rms_mm["nonlinear"] > 10 * d.tcp_rms_mm["classical"]


@pytest.mark.benchmark
def test_effects_table(rotary: Robot) -> None:
    """How much each effect moves the error (docs/montecarlo-inputs.md): rotary Delta, the example
    tolerances and tracker, 60 full poses, 50 region poses, 100 draws per line."""
    q = plan(rotary, 60)
    tol = load_tolerances(ROOT / "examples" / "tolerances.toml")
    ins = load_instrument(ROOT / "examples" / "tracker.toml")
    configs = {
        "modelled only": Effects(),
        "play 5 um": Effects(play_mm=0.005),
        "play 20 um": Effects(play_mm=0.02),
        "+5 K, steel": Effects(delta_t_k=5.0),
        "sag 2e-4 mm/N, 1 kg": Effects(compliance_mm_per_n=2e-4, payload_kg=1.0),
        "sag 2e-4 mm/N, 6 kg": Effects(compliance_mm_per_n=2e-4, payload_kg=6.0),
    }
    p95 = {}
    lines = []
    for name, eff in configs.items():
        setup = mc.build_setup(
            rotary, q, tolerances=tol, instrument=ins, effects=eff, strategies=["nonlinear"], region_poses=50
        )
        res = mc.run_draws(setup, 3, range(100))
        assert not any(d.failures for d in res)
        rms = np.array([d.tcp_rms_mm["nonlinear"] for d in res]) * 1000
        mx = np.array([d.tcp_max_mm["nonlinear"] for d in res]) * 1000
        p95[name] = float(np.percentile(rms, 95))
        lines.append(
            f"{name:22s} RMS p50 {np.median(rms):5.1f} p95 {p95[name]:5.1f} um, max p95 "
            f"{np.percentile(mx, 95):5.1f} um"
        )
    print("\nnonlinear strategy, 100 draws:\n" + "\n".join(lines))
    base = p95["modelled only"]
    assert base < p95["play 5 um"] < p95["play 20 um"]
    assert p95["+5 K, steel"] > 3 * base
    # 1 kg sags the plate by about 1 um RMS: lost in the 13 um (it adds to the error vectorially).
    assert p95["sag 2e-4 mm/N, 1 kg"] == pytest.approx(base, rel=0.03)
    assert p95["sag 2e-4 mm/N, 6 kg"] > base + 1.0


def test_a_failed_first_order_step_fails_both_complete_strategies(
    small_setup: mc.StudySetup, monkeypatch: pytest.MonkeyPatch
) -> None:
    def singular(*args: object, **kwargs: object) -> np.ndarray:
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(fastfit, "first_order", singular)
    d = mc.run_draws(small_setup, 0, [0])[0]
    assert set(d.failures) == {"classical", "first-order", "nonlinear"}
    assert set(d.tcp_rms_mm) == {"none"}
