"""Heights and distances files: reading, writing and every bad input (issue 11, section 1)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pkmcal.data import Distances, Heights
from pkmcal.errors import PkmcalError
from pkmcal.io.measurements import read_distances, read_heights, write_distances, write_heights
from pkmcal.params import ParameterLayout

IRB360 = Path(__file__).resolve().parents[1] / "examples" / "irb360.toml"
MM3 = ParameterLayout(names=("q1", "q2", "q3"), units=("mm", "mm", "mm"))


def _write(tmp_path: Path, text: str, name: str = "f.csv", newline: str = "\n", bom: bool = False) -> Path:
    p = tmp_path / name
    data = text.replace("\n", newline).encode()
    p.write_bytes((b"\xef\xbb\xbf" if bom else b"") + data)
    return p


# ------------------------------------------------------------------------------------------ heights
def test_heights_read_mm_joints_with_labels(tmp_path: Path) -> None:
    p = _write(tmp_path, "pose,q1,q2,q3,z\nc,200,201.5,199,0\np1,210,190,195,0.25\n")
    h = read_heights(p, MM3)
    np.testing.assert_array_equal(h.q, [[200, 201.5, 199], [210, 190, 195]])
    np.testing.assert_array_equal(h.z, [0, 0.25])
    assert h.labels == ("c", "p1") and h.count == 2 and h.source == str(p)


def test_heights_default_joints_are_degrees_and_labels_numbered(tmp_path: Path) -> None:
    p = _write(tmp_path, "q1,q2,q3,z\n10,20,30,-1000\n-5,15,25,-1010\n", newline="\r\n", bom=True)
    h = read_heights(p)
    np.testing.assert_allclose(h.q, np.radians([[10, 20, 30], [-5, 15, 25]]))
    assert h.labels == ("1", "2")


@pytest.mark.parametrize("joints", [None, MM3])
def test_heights_round_trip(tmp_path: Path, joints: ParameterLayout | None) -> None:
    rng = np.random.default_rng(0)
    q = rng.uniform(0.1, 1.0, (5, 3)) * (1.0 if joints is None else 300.0)
    h = Heights(q=q, z=rng.normal(size=5), labels=tuple(f"h{k}" for k in range(5)), source="sim")
    write_heights(tmp_path / "h.csv", h, joints)
    back = read_heights(tmp_path / "h.csv", joints)
    np.testing.assert_allclose(back.q, h.q, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(back.z, h.z)
    assert back.labels == h.labels


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("pose,q1,q2,q3,z\n", r"f\.csv has a header but no data rows \(at least 1"),
        ("q1,q2,z\n1,2,3\n", r"needs columns q1,q2,q3,z; missing: q3"),
        ("q1,q2,q3\n1,2,3\n", r"missing: z"),
        ("q1,q2,q3,z\n1,2,3,nan\n", r"row 2, column z: 'nan' is not a finite number"),
        ("q1,q2,q3,z\n1,2,3,0\n1,2,3,inf\n", r"row 3, column z: 'inf' is not a finite number"),
        ("q1,q2,q3,z\n1,2,3,\n", r"row 2, column z: empty cell"),
        ("q1,q2,q3,z\n1,x,3,0\n", r"row 2, column q2: 'x' is not a number"),
        ("q1;q2;q3;z\n1;2;3;0\n", r"';' as separator"),
        ("pose,q1,q2,q3,z\na,1,2,3,0\n,1,2,4,0\n", r"row 3, column pose: empty cell"),
        (
            "pose,q1,q2,q3,z\na,1,2,3,0\n\nb,1,2,4,0\na,2,2,2,0\n",
            r"row 5, column pose: label 'a' is already used in row 2",
        ),
        ("q1,q2,q3,z\n1,2,3,0,7\n", r"row 2: 5 cells but the header has 4"),
        ("q1,q2,q3,z\n1,2,3,1e7\n", r"row 2, column z: '1e7' is not a plausible value"),
    ],
)
def test_heights_bad_input(tmp_path: Path, text: str, match: str) -> None:
    with pytest.raises(PkmcalError, match=match):
        read_heights(_write(tmp_path, text), MM3)


def test_heights_radians_like_degrees_refused(tmp_path: Path) -> None:
    p = _write(tmp_path, "q1,q2,q3,z\n0.1,0.2,0.3,0\n0.2,0.1,0.3,0\n0.3,0.2,0.1,0\n")
    with pytest.raises(PkmcalError, match=r"look like radians"):
        read_heights(p)
    assert read_heights(p, MM3).count == 3  # mm joints may be small


def test_heights_not_utf8(tmp_path: Path) -> None:
    p = tmp_path / "h.csv"
    p.write_bytes(b"q1,q2,q3,z\n1,2,3,0\n1,2,\xe93,0\n")
    with pytest.raises(PkmcalError, match=r"row 3: byte 0xe9 is not UTF-8"):
        read_heights(p, MM3)


def test_heights_constructor_checks() -> None:
    with pytest.raises(PkmcalError, match=r"height 2 is not finite"):
        Heights(q=np.zeros((2, 3)), z=np.array([0.0, np.nan]))
    with pytest.raises(PkmcalError, match=r"shape \(2,\)"):
        Heights(q=np.zeros((2, 3)), z=np.zeros(3))
    with pytest.raises(PkmcalError, match=r"label 'a' is used by height 1 and 2"):
        Heights(q=np.zeros((2, 3)), z=np.zeros(2), labels=("a", "a"))
    sub = Heights(q=np.arange(9.0).reshape(3, 3), z=np.arange(3.0)).subset(np.array([2, 0]))
    assert sub.labels == ("3", "1") and sub.z.tolist() == [2.0, 0.0]


# ---------------------------------------------------------------------------------------- distances
D_HEAD = "pose,q1a,q2a,q3a,q1b,q2b,q3b,distance\n"


def test_distances_read_and_round_trip(tmp_path: Path) -> None:
    p = _write(tmp_path, D_HEAD + "x1,200,200,200,210,190,200,25.4\nx2,180,200,220,220,200,180,50\n")
    d = read_distances(p, MM3)
    np.testing.assert_array_equal(d.q_a[1], [180, 200, 220])
    np.testing.assert_array_equal(d.q_b[0], [210, 190, 200])
    np.testing.assert_array_equal(d.distance, [25.4, 50])
    assert d.labels == ("x1", "x2")
    write_distances(tmp_path / "d.csv", d, MM3)
    back = read_distances(tmp_path / "d.csv", MM3)
    assert back.labels == d.labels
    np.testing.assert_array_equal(back.q_a, d.q_a)
    np.testing.assert_array_equal(back.q_b, d.q_b)
    np.testing.assert_array_equal(back.distance, d.distance)


def test_distances_default_joints_degrees(tmp_path: Path) -> None:
    p = _write(tmp_path, "q1a,q2a,q3a,q1b,q2b,q3b,distance\n10,20,30,20,20,30,100\n")
    d = read_distances(p)
    np.testing.assert_allclose(d.q_b, np.radians([[20, 20, 30]]))
    assert d.labels == ("1",)
    write_distances(tmp_path / "d2.csv", d)
    assert (tmp_path / "d2.csv").read_text().splitlines()[0] == "pose,q1a,q2a,q3a,q1b,q2b,q3b,distance"


@pytest.mark.parametrize(
    ("rows", "match"),
    [
        ("", r"no data rows \(at least 1"),
        ("a,1,2,3,4,5,6,0\n", r"row 2, column distance: '0' is not a distance; it must be > 0 mm"),
        ("a,1,2,3,4,5,6,-3\n", r"row 2, column distance: '-3' is not a distance"),
        ("a,1,2,3,4,5,6,nan\n", r"row 2, column distance: 'nan' is not a finite number"),
        ("a,1,2,3,,,,10\n", r"row 2: the distance pair misses its pose b \(columns q1b,q2b,q3b are empty\)"),
        (
            "a,1,2,3,4,5,6,1\nb,,,,4,5,6,10\n",
            r"row 3: the distance pair misses its pose a \(columns q1a,q2a,q3a",
        ),
        ("a,,,,,,,10\n", r"row 2: the distance pair misses both poses"),
        ("a,1,2,3,4,,6,10\n", r"row 2, column q2b: empty cell"),
        ("a,1,2,3,1,2,3,10\n", r"row 2: the joints of poses a and b are identical"),
        ("a,1,2,3,4,5,6,10\na,1,2,3,4,5,7,10\n", r"row 3, column pose: label 'a' is already used in row 2"),
    ],
)
def test_distances_bad_input(tmp_path: Path, rows: str, match: str) -> None:
    with pytest.raises(PkmcalError, match=match):
        read_distances(_write(tmp_path, D_HEAD + rows), MM3)


def test_distances_missing_columns_named(tmp_path: Path) -> None:
    p = _write(tmp_path, "q1a,q2a,q3a,q1b,q2b,distance\n1,2,3,4,5,6\n")
    with pytest.raises(PkmcalError, match=r"missing: q3b"):
        read_distances(p, MM3)
    p = _write(tmp_path, "q1,q2,q3,z\n1,2,3,0\n")
    with pytest.raises(PkmcalError, match=r"missing: q1a, q2a, q3a, q1b, q2b, q3b, distance"):
        read_distances(p, MM3)


def test_distances_constructor_checks() -> None:
    qa, qb = np.zeros((1, 3)), np.ones((1, 3))
    with pytest.raises(PkmcalError, match=r"distance 1 is -1\.0; a distance must be > 0 mm"):
        Distances(q_a=qa, q_b=qb, distance=np.array([-1.0]))
    with pytest.raises(PkmcalError, match=r"distance 1 has identical joints"):
        Distances(q_a=qa, q_b=qa, distance=np.array([1.0]))
    with pytest.raises(PkmcalError, match=r"must have the same shape"):
        Distances(q_a=qa, q_b=np.ones((2, 3)), distance=np.array([1.0]))


# ------------------------------------------------------------------------- poses with a label column
def _campaign_file(tmp_path: Path, blunder_row: int | None = None) -> tuple[Path, list[str]]:
    """A simulated rotary Delta's poses as a measuring campaign writes them: ``pose,q1,q2,q3,x,y,z,...``
    with its own labels (``P01`` ...) and an extra ``operator`` column; a 2 mm blunder on one row."""
    import pkmcal
    from pkmcal import robots
    from pkmcal.io.measurements import write_measurements
    from pkmcal.simulation import random_errors, simulate_measurements

    rng = np.random.default_rng(4)
    model = robots.model_of(pkmcal.load_robot(IRB360), "complete")
    dk = random_errors(model.layout, 0.03, 0.003, rng)
    m = simulate_measurements(model, dk, model.workspace_joints(30, rng), 0.01, 0.002, rng)
    plain = tmp_path / "plain.csv"
    write_measurements(plain, m)
    lines = plain.read_text().splitlines()
    labels = [f"P{k + 1:02d}" for k in range(len(lines) - 1)]
    out = ["pose," + lines[0] + ",operator"]
    for k, line in enumerate(lines[1:]):
        cells = line.split(",")
        if k == blunder_row:
            cells[3] = str(float(cells[3]) + 2.0)  # x, 2 mm off
        out.append(f"{labels[k]}," + ",".join(cells) + ",ann")
    p = tmp_path / "campaign.csv"
    p.write_text("\n".join(out) + "\n")
    return p, labels


def test_pose_column_without_target_is_the_poses_labels(tmp_path: Path) -> None:
    """Issue 19: a ``pose`` column was taken for the plate-target format ("target measurements need both
    columns pose and target; missing: target"); without a ``target`` column it is the poses' labels."""
    from pkmcal.io.measurements import read_measurements

    p, labels = _campaign_file(tmp_path)
    m = read_measurements(p)
    assert not m.has_targets and m.n_poses == 30 and m.rotvec is not None
    assert m.labels == tuple(labels)
    assert m.observation_labels[:3] == ("P01", "P02", "P03")
    # A target column still means the target format, which needs pose too.
    t = _write(tmp_path, "target,q1,q2,q3,x,y,z\nT1,10,20,30,1,2,-300\n", "t.csv")
    with pytest.raises(PkmcalError, match="need both columns pose and target; missing: pose"):
        read_measurements(t)
    # Labels are checked as in the height and distance files: unique, not empty.
    text = p.read_text().replace("\nP02,", "\nP01,", 1)
    with pytest.raises(PkmcalError, match=r"row 3, column pose: label 'P01' is already used in row 2"):
        read_measurements(_write(tmp_path, text, "dup.csv"))


def test_pose_labels_name_the_outliers_in_the_warning_the_file_and_the_report(tmp_path: Path) -> None:
    import json

    from cli_runner import run_cli
    from figure_digest import digest_figures

    p, labels = _campaign_file(tmp_path, blunder_row=6)
    out, report = tmp_path / "c.json", tmp_path / "r.html"
    with digest_figures():  # the report's words are checked, not its figures (tests/figure_digest.py)
        res = run_cli(
            "identify", "--robot", IRB360, "--measurements", p, "--out", out, "--report", report,
            "--method", "first-order", "--validate", "none",
        )  # fmt: skip
    assert res.returncode == 0, res.stderr
    data = json.loads(out.read_text())
    assert [o["pose"] for o in data["outliers"]["poses"]] == ["P07"]
    assert data["pose_residuals"]["labels"] == labels
    assert "P07 (" in res.stdout + res.stderr
    assert "P07" in report.read_text()
