"""Chi-square distribution helpers (no SciPy): CDF and quantile."""
import math


def chi2_cdf(x, k):
    """P(X <= x) for X ~ chi^2 with k dof (regularised lower incomplete gamma)."""
    if x <= 0:
        return 0.0
    a, y = 0.5 * k, 0.5 * x
    if y < a + 1:
        # series: converges fast below the mode
        term = total = 1.0 / a
        n = a
        while abs(term) > 1e-15 * abs(total):
            n += 1
            term *= y / n
            total += term
        return total * math.exp(-y + a * math.log(y) - math.lgamma(a))
    # continued fraction (Lentz) for the upper tail
    tiny = 1e-300
    b = y + 1 - a
    c = 1 / tiny
    d = 1 / b
    h = d
    for i in range(1, 500):
        an = -i * (i - a)
        b += 2
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1 / d
        h *= d * c
        if abs(d * c - 1) < 1e-15:
            break
    return 1.0 - h * math.exp(-y + a * math.log(y) - math.lgamma(a))


def chi2_ppf(p, k):
    """Quantile of chi^2 with k dof, by bisection on the CDF (to 1e-10 relative)."""
    if not 0 < p < 1:
        raise ValueError(f"chi2_ppf: probability must be in (0, 1), got {p}")
    lo, hi = 0.0, max(1.0, 2.0 * k)
    while chi2_cdf(hi, k) < p:
        hi *= 2
    while hi - lo > 1e-10 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if chi2_cdf(mid, k) < p else (lo, mid)
    return 0.5 * (lo + hi)
