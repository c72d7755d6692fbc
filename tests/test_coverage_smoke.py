"""The machinery of bench/bench_coverage.py (the Monte-Carlo check of the uncertainties), on a few draws.

The statistics themselves need hundreds of draws and are in the bench, not here.
"""

import importlib.util
import json
import sys
from collections import Counter
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "bench_coverage.py"


@pytest.fixture(scope="module")
def bc() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_coverage", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_coverage"] = module  # dataclasses look the module up by name
    spec.loader.exec_module(module)
    return module


def test_one_draw_compares_every_free_parameter_with_its_noiseless_reference(bc: ModuleType) -> None:
    d = bc.one_draw("full", np.random.default_rng(5), validate=True)
    assert set(d.z) == set(bc.REFERENCES)
    # Full pose on 50 poses frees 42 of the 51 errors; each is compared, none is lost to a changed free set.
    assert len(d.free_set) == 42 and d.reference_differs == 0
    for z in d.z.values():
        assert set(z) == set(d.free_set)
        v = np.array(list(z.values()))
        assert np.all(np.isfinite(v)) and np.all(v != 0.0)
        # Against the wrong truth (the raw true errors, which the base parameters do not estimate) the mean
        # z^2 is in the tens; against the reference it is near 1.
        assert np.mean(v**2) < 5.0
    assert d.achieved_ms > 0 and d.predicted_ms > 0
    assert d.validation is not None and all(x > 0 for x in d.validation)
    assert 0.7 < d.sigma0 < 1.3


def test_tracker_joint_draw_records_the_frame_rotation_against_the_true_frame(bc: ModuleType) -> None:
    d = bc.one_draw("tracker-joint", np.random.default_rng(6), validate=False)
    assert d.validation is None
    assert d.frame_rotation_error_deg is not None and len(d.frame_rotation_error_deg) == 3
    frame = {n for n in d.free_set if n.startswith("frame_r")}
    assert frame and frame <= set(d.z["same_held"])


def test_summary_of_known_draws(bc: ModuleType) -> None:
    draws = [
        bc.Draw(
            z={k: {"a": 0.0, "b": 1.0, "c": 3.0} for k in bc.REFERENCES}, achieved_ms=4.0, predicted_ms=1.0
        ),
        bc.Draw(
            z={k: {"a": -1.0, "b": 2.5, "c": 0.5} for k in bc.REFERENCES}, achieved_ms=0.0, predicted_ms=1.0
        ),
    ]
    r = bc.summarise(draws, Counter({"boom": 1}), seconds=3.0)
    c = r["coverage"]["same_held"]
    assert c["value"] == pytest.approx(4 / 6) and c["intervals"] == 6
    assert c["binomial_se"] == pytest.approx(np.sqrt((4 / 6) * (2 / 6) / 6))
    assert c["mean_z2"] == pytest.approx((0 + 1 + 9 + 1 + 6.25 + 0.25) / 6)
    assert not c["meets_93_97"]
    assert r["tcp"]["ratio"] == pytest.approx(np.sqrt(2.0))
    assert r["failed_draws"] == 1 and r["seconds_per_draw"] == pytest.approx(1.0)


def test_script_writes_its_json(bc: ModuleType, tmp_path: Path) -> None:
    out = tmp_path / "coverage.json"
    bc.main(["--draws", "2", "--modes", "targets", "--validate-every", "0", "--out", str(out), "--quiet"])
    data = json.loads(out.read_text())
    r = data["modes"]["targets"]
    assert list(data["modes"]) == ["targets"] and r["draws"] + r["failed_draws"] == 2
    assert r["coverage"]["same_held"]["parameters_per_draw"] > 30
    assert "validation" not in r and data["setup"]["draws"] == 2
    with pytest.raises(SystemExit):
        bc.main(["--modes", "bogus", "--out", str(out), "--quiet"])
