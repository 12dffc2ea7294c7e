import numpy as np
import pytest
from scipy import stats

from services.verify import Gamma, fit_gamma


@pytest.mark.parametrize("k,theta", [(0.7, 3.0), (3.0, 2.0), (12.0, 0.25)])
def test_fit_recovers_known_parameters_and_agrees_with_scipy(k, theta):
    x = np.random.default_rng(1).gamma(k, theta, size=20000)
    g = fit_gamma(x)
    assert g.k == pytest.approx(k, rel=0.04)
    assert g.theta == pytest.approx(theta, rel=0.04)
    assert g.n == 20000
    ks, _, ts = stats.gamma.fit(x, floc=0)
    assert g.k == pytest.approx(ks, rel=1e-4)
    assert g.theta == pytest.approx(ts, rel=1e-4)


def test_logpdf_is_scipys_and_the_likelihood_is_flat_below_the_mode():
    g = Gamma(4.0, 0.5)
    x = np.linspace(0.05, 8, 50)
    np.testing.assert_allclose(g.logpdf(x), stats.gamma.logpdf(x, 4.0, scale=0.5), rtol=1e-10)
    ll = g.log_likelihood(x)
    assert np.all(np.diff(ll) <= 1e-12)
    assert g.mode == pytest.approx(1.5)
    np.testing.assert_allclose(ll[x <= 1.5], g.logpdf(1.5))
    np.testing.assert_allclose(ll[x > 1.5], g.logpdf(x[x > 1.5]))


def test_sum_over_cameras_is_the_summed_gamma():
    rng = np.random.default_rng(2)
    g = Gamma(2.5, 1.2)
    s = rng.gamma(g.k, g.theta, size=(30000, 3)).sum(axis=1)
    fit = fit_gamma(s)
    assert fit.k == pytest.approx(g.summed(3).k, rel=0.04)
    assert fit.theta == pytest.approx(g.theta, rel=0.04)


def test_bad_samples_and_parameters_are_refused():
    with pytest.raises(ValueError, match="at least 2 samples"):
        fit_gamma([1.0])
    with pytest.raises(ValueError, match="positive and finite"):
        fit_gamma([1.0, -2.0, 3.0])
    with pytest.raises(ValueError, match="all equal"):
        fit_gamma([2.0, 2.0, 2.0])
    with pytest.raises(ValueError, match="positive and finite"):
        Gamma(0.0, 1.0)
    assert Gamma.from_dict(Gamma(2.0, 3.0, 5).to_dict()) == Gamma(2.0, 3.0, 5)
