"""The paper's 20th-order polynomial approximation of the CEINMS tendon stiffness.

The seed paper replaces the spline stiffness of CEINMS by a 20th-order polynomial in tendon strain
(section II.A). Here the target is the exact derivative d f_t / d strain of the CEINMS default
tendon spline (:func:`fmu_src.curves.ceinms_tendon_stiffness_strain`) on the working strain range
[0, 0.05] (slack to about 1.6 F0, beyond any force in the hopping and gait tasks; the toe region
ends at 0.0123 and F0 is reached at 0.032). It is fitted by least squares in the Chebyshev basis
on the range mapped to [-1, 1] (a monomial basis of order 20 would be hopelessly ill-conditioned)
and evaluated with Clenshaw's recurrence, so it is a CasADi expression like every other curve.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.polynomial import Chebyshev

from fmu_src import curves

TENDON_POLYNOMIAL_ORDER = 20
#: Working strain range of the fit [1].
TENDON_POLYNOMIAL_STRAIN_RANGE = (0.0, 0.05)
#: Samples of the fit and of the error report (uniform, end points included).
_FIT_SAMPLES = 4001


def _target(strain: np.ndarray) -> np.ndarray:
    return curves.spline_numpy(curves.ceinms_spline("tendon_force_strain"), strain, derivative=1)


@functools.lru_cache(maxsize=1)
def ceinms_tendon_stiffness_polynomial() -> Chebyshev:
    """The fitted polynomial k(strain) [F0 per unit strain] as a numpy Chebyshev series."""
    strain = np.linspace(*TENDON_POLYNOMIAL_STRAIN_RANGE, _FIT_SAMPLES)
    return Chebyshev.fit(strain, _target(strain), TENDON_POLYNOMIAL_ORDER,
                         domain=list(TENDON_POLYNOMIAL_STRAIN_RANGE))


def tendon_stiffness_polynomial(tendon_strain):
    """Polynomial CEINMS tendon stiffness d f_t / d strain [1] (float or CasADi expression).

    Valid on :data:`TENDON_POLYNOMIAL_STRAIN_RANGE`; outside it the polynomial is extrapolated
    (and soon meaningless), so callers clip the strain.
    """
    series = ceinms_tendon_stiffness_polynomial()
    low, high = TENDON_POLYNOMIAL_STRAIN_RANGE
    t = (2.0 * tendon_strain - (low + high)) / (high - low)
    coef = [float(v) for v in series.coef]
    # Clenshaw recurrence for sum c_k T_k(t)
    b1, b2 = 0.0, 0.0
    for c in reversed(coef[1:]):
        b1, b2 = 2.0 * t * b1 - b2 + c, b1
    return t * b1 - b2 + coef[0]


def tendon_stiffness_polynomial_fit_error() -> dict[str, float]:
    """Fit error on the working range [F0 per unit strain]: max |error|, RMS, and both relative
    to the largest stiffness on the range."""
    strain = np.linspace(*TENDON_POLYNOMIAL_STRAIN_RANGE, _FIT_SAMPLES)
    target = _target(strain)
    error = ceinms_tendon_stiffness_polynomial()(strain) - target
    peak = float(np.max(np.abs(target)))
    max_abs = float(np.max(np.abs(error)))
    rms = float(np.sqrt(np.mean(error ** 2)))
    return {"max_abs": max_abs, "rms": rms, "max_relative": max_abs / peak,
            "rms_relative": rms / peak}
