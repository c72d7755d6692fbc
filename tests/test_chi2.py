"""pkmcal.chi2 against scipy.stats (which pkmcal does not import, for its start-up time)."""

import numpy as np
import pytest
import scipy.stats

from pkmcal import chi2


@pytest.mark.parametrize("dof", [1, 2, 3, 6, 17.5, 250])
def test_chi2_and_chi_equal_scipy_stats(dof: float) -> None:
    x = np.array([0.0, 1e-6, 0.3, 1.0, 2.5, dof, 3.0 * dof + 10.0])
    np.testing.assert_allclose(chi2.chi2_sf(x, dof), scipy.stats.chi2.sf(x, dof), rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(chi2.chi2_cdf(x, dof), scipy.stats.chi2.cdf(x, dof), rtol=1e-12, atol=1e-300)
    assert chi2.chi2_median(dof) == pytest.approx(scipy.stats.chi2.median(dof), rel=1e-12)
    r = np.sqrt(x)
    np.testing.assert_allclose(chi2.chi_cdf(r, dof), scipy.stats.chi.cdf(r, dof), rtol=1e-12, atol=1e-300)
    assert chi2.chi_cdf(np.array([-1.0]), dof)[0] == 0.0
    for p in (0.025, 0.5, 0.975):
        assert chi2.chi_ppf(p, dof) == pytest.approx(scipy.stats.chi.ppf(p, dof), rel=1e-10)


def test_importing_the_command_line_does_not_import_scipy_stats() -> None:
    import subprocess
    import sys

    modules = "pkmcal.cli, pkmcal.identification.workflow, pkmcal.report"
    code = f"import sys, {modules}; print('scipy.stats' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
