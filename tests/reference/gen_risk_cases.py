#!/usr/bin/env python3
"""Reference collision probabilities for tests/risk.rs, computed with the PyPI package gx2.

Each case is a Gaussian N(mean, cov) and an ellipsoid {x : (x-c)^T E (x-c) <= 1}; the
reference is P((x-c)^T E (x-c) <= 1). gx2 is used end to end, independently of the Rust
code: gx2.norm_quad_to_gx2_params reduces the quadratic form of the normal vector to a
generalised chi-square (its own eigen-decomposition), then the probability is computed by

* gx2.ruben      Ruben's series (a positive mixture of central chi-square cdfs: no
                 cancellation in the lower tail), when it converges within N_RUBEN terms;
* ray            gx2's ray-trace method: gx2._ray.norm_prob_across_rays gives the exact
                 probability along each line through the mean (in the standardised space of the
                 normal), which is integrated over directions here rather than by gx2's own
                 wrapper (int_norm_ray): its adaptive integral over the raw angles misses the
                 kinks where rays graze the ellipsoid (5e-5 off Ruben on one case here), and its
                 3-D version fails under numpy 2. In 2-D the angle integral is split at the two
                 grazing directions (scipy quad, relative tolerance 1e-13). In 3-D, with the mean
                 outside, the directions that hit form an elliptic cone {n : n^T B n >= 0},
                 B = b b^T - 4 (q0 - 1) A for the standardised quadratic z^T A z + b^T z + q0;
                 in coordinates about the cone's axis, n = cos(a) v + sin(a) (cos(t) e1 +
                 sin(t) e2), the grazing angle a_max(t) is explicit, and the integral is
                 Gauss-Legendre in s (a = a_max (1 - s^2), which makes the chord-length square
                 root at the rim smooth) times the periodic trapezoid rule in t, doubled until
                 two successive grids agree to 1e-12. With the mean inside every ray hits once
                 each way and the same doubling runs over the plain hemisphere;
* gx2.imhof      Imhof's inversion, only where the probability is above 1e-7 (below that the
                 subtraction from 1/2 limits it), recorded as a gross check only: its adaptive
                 quadrature of an oscillating integrand can be off by 1% for the most elongated
                 forms here (a 1e8-sample Monte Carlo sided with the ray value on such a case).

The reference is Ruben where it converged, else the ray value. Where both ran they must agree
to MAX_DISAGREEMENT (relative), Imhof to IMHOF_CHECK, and, for probabilities above 1e-4, a
plain Monte Carlo of MC_SAMPLES samples (numpy, fixed seed) to 5 standard errors, or the script
stops. The Rust test then holds its own exact method to 1e-6 relative against these values.

Mean positions are chosen so that the probabilities spread from ~0.5 down to ~1e-12: the mean
sits at distance s from the obstacle centre along a fixed direction, with s found by bisection
on log10 of a quick gx2 value (p_fast); the bisection only places the case, the stored value
is computed afterwards as above.

Regenerate (from the repository root):

    python3 -m venv /tmp/gx2venv && /tmp/gx2venv/bin/pip install gx2==1.5
    /tmp/gx2venv/bin/python tests/reference/gen_risk_cases.py > tests/reference/risk_cases.json

It takes several minutes, most of it placing the 3-D cases.
"""

import json
import math
import sys
import warnings

import numpy as np
import gx2
from scipy.integrate import quad
from scipy.linalg import sqrtm
from gx2._ray import norm_prob_across_rays

warnings.simplefilter("ignore")

N_RUBEN = 30000
MAX_DISAGREEMENT = 1e-8
IMHOF_CHECK = 5e-2
MC_SAMPLES = 4_000_000


def rot2(angle_deg):
    a = math.radians(angle_deg)
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def rot3(a, b, c):
    ca, sa, cb, sb, cc, sc = math.cos(a), math.sin(a), math.cos(b), math.sin(b), math.cos(c), math.sin(c)
    rz = np.array([[ca, -sa, 0], [sa, ca, 0], [0, 0, 1]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    rx = np.array([[1, 0, 0], [0, cc, -sc], [0, sc, cc]])
    return rz @ ry @ rx


def ellipsoid(semi_axes, rot):
    e = rot @ np.diag(1.0 / np.asarray(semi_axes, float) ** 2) @ rot.T
    return 0.5 * (e + e.T)


def covariance(variances, rot):
    s = rot @ np.diag(np.asarray(variances, float)) @ rot.T
    return 0.5 * (s + s.T)


def quad_of(center, shape):
    return {"q2": shape, "q1": -2.0 * shape @ center, "q0": float(center @ shape @ center)}


def gx2_params(mean, cov, center, shape):
    return gx2.norm_quad_to_gx2_params(mean.reshape(-1, 1), cov, quad_of(center, shape), merge=False)


def p_ruben(mean, cov, center, shape):
    w, k, l, s, m = gx2_params(mean, cov, center, shape)
    p, _ = gx2.ruben(1.0, w, k, l, m, n_ruben=N_RUBEN)
    p = float(p)
    return p if math.isfinite(p) and p > 0 else None


def standardised(mean, cov, center, shape):
    """The quadratic (x-c)^T E (x-c) - 1 in the standardised coordinates gx2 traces rays in,
    z = cov^{-1/2} (x - mean) (gx2._helpers.standard_quad): z^T A z + b^T z + q0m1."""
    sv = np.real(sqrtm(cov))
    d = mean - center
    return sv @ shape @ sv, 2.0 * sv @ shape @ d, float(d @ shape @ d) - 1.0


def rays(mean, cov, center, shape, n_z):
    """gx2's probability on each line through the mean along the columns of n_z (both
    directions together)."""
    p, _, _, _ = norm_prob_across_rays(mean, cov, quad_of(center, shape), n_z, side="lower",
                                       output="prob", precision="basic", fun_level=np.array([1.0]))
    return np.asarray(p, float).ravel()


def p_ray_2d(mean, cov, center, shape, rel):
    a, b, q0m1 = standardised(mean, cov, center, shape)
    edges = [0.0, math.pi]
    if q0m1 > 0:
        ev, vec = np.linalg.eigh(np.outer(b, b) - 4.0 * q0m1 * a)
        if ev[0] < 0 < ev[1]:
            for sign in (1.0, -1.0):
                n = vec[:, 1] * math.sqrt(-ev[0]) + sign * vec[:, 0] * math.sqrt(ev[1])
                edges.append(math.atan2(n[1], n[0]) % math.pi)
        else:
            return 0.0
    edges = sorted(edges)

    def f(th):
        return rays(mean, cov, center, shape, np.array([[math.cos(th)], [math.sin(th)]]))[0]

    # P = (1/(2 pi)) * integral over [0, pi) of the two-sided line probability.
    return sum(quad(f, lo, hi, epsabs=0.0, epsrel=rel, limit=1000)[0]
               for lo, hi in zip(edges[:-1], edges[1:])) / (2.0 * math.pi)


def p_ray_3d(mean, cov, center, shape, rel, start=(32, 64), max_doublings=6):
    a, b, q0m1 = standardised(mean, cov, center, shape)
    if q0m1 > 0:
        ev, vec = np.linalg.eigh(np.outer(b, b) - 4.0 * q0m1 * a)
        if not ev[2] > 0:
            return 0.0
        mu1, mu2, mup = ev
        e1, e2, v = vec[:, 0], vec[:, 1], vec[:, 2]

        def grid(ns, nt):
            s, ws = np.polynomial.legendre.leggauss(ns)
            s, ws = 0.5 * (s + 1.0), 0.5 * ws
            t = 2.0 * math.pi * np.arange(nt) / nt
            amax = np.arctan(np.sqrt(mup / -(mu1 * np.cos(t) ** 2 + mu2 * np.sin(t) ** 2)))
            al = amax[None, :] * (1.0 - s[:, None] ** 2)
            jac = 2.0 * amax[None, :] * s[:, None] * np.sin(al)
            n = (np.cos(al)[None] * v[:, None, None]
                 + np.sin(al)[None] * (np.cos(t)[None, None, :] * e1[:, None, None]
                                       + np.sin(t)[None, None, :] * e2[:, None, None]))
            p = rays(mean, cov, center, shape, n.reshape(3, -1)).reshape(al.shape)
            # One nappe of the cone: P = (1/(4 pi)) * integral of the two-sided probability.
            return float(np.sum(ws[:, None] * jac * p) * (2.0 * math.pi / nt) / (4.0 * math.pi))
    else:
        def grid(ns, nt):
            th, wt = np.polynomial.legendre.leggauss(ns)
            th, wt = 0.25 * math.pi * (th + 1.0), 0.25 * math.pi * wt
            ph = 2.0 * math.pi * np.arange(nt) / nt
            n = np.stack([np.sin(th)[:, None] * np.cos(ph)[None, :],
                          np.sin(th)[:, None] * np.sin(ph)[None, :],
                          np.cos(th)[:, None] * np.ones(nt)[None, :]])
            p = rays(mean, cov, center, shape, n.reshape(3, -1)).reshape(ns, nt)
            # Upper hemisphere: P = (1/(4 pi)) * integral of the two-sided probability.
            return float(np.sum(wt[:, None] * np.sin(th)[:, None] * p) * (2.0 * math.pi / nt) / (4.0 * math.pi))

    ns, nt = start
    prev = grid(ns, nt)
    for k in range(max_doublings):
        ns, nt = 2 * ns, 2 * nt
        cur = grid(ns, nt)
        # A zero must survive two doublings (a narrow peak can fall between coarse nodes).
        if abs(cur - prev) <= rel * abs(cur) and (cur != 0.0 or k >= 1):
            return cur
        prev = cur
    sys.exit(f"3-D ray integral did not settle: {prev} vs {cur}")


def p_ray(mean, cov, center, shape, rel=1e-13):
    if mean.size == 2:
        return p_ray_2d(mean, cov, center, shape, rel)
    return p_ray_3d(mean, cov, center, shape, max(rel, 1e-12))


def p_fast(mean, cov, center, shape):
    """A quick value to place a case by (Ruben with a small cap, else a loose ray integral)."""
    w, k, l, s, m = gx2_params(mean, cov, center, shape)
    p = float(gx2.ruben(1.0, w, k, l, m, n_ruben=3000)[0])
    if math.isfinite(p) and p > 0:
        return p
    if mean.size == 2:
        return p_ray_2d(mean, cov, center, shape, 1e-6)
    return p_ray_3d(mean, cov, center, shape, 1e-4, start=(16, 32), max_doublings=3)


def p_imhof(mean, cov, center, shape):
    w, k, l, s, m = gx2_params(mean, cov, center, shape)
    p, _ = gx2.imhof(1.0, w, k, l, s, m, side="lower", AbsTol=1e-16, RelTol=1e-12)
    return float(np.asarray(p).ravel()[0])


def monte_carlo(mean, cov, center, shape, seed=20240611):
    rng = np.random.default_rng(seed)
    chol = np.linalg.cholesky(cov)
    hits = 0
    for _ in range(MC_SAMPLES // 1_000_000):
        x = mean - center + rng.standard_normal((1_000_000, mean.size)) @ chol.T
        hits += int(np.sum(np.einsum("ij,jk,ik->i", x, shape, x) <= 1.0))
    p = hits / MC_SAMPLES
    return p, math.sqrt(max(p * (1.0 - p), 1.0 / MC_SAMPLES) / MC_SAMPLES)


def place(center, shape, cov, direction, target, s_lo, s_hi):
    """Distance s along `direction` from the obstacle centre where the probability is about
    `target` (bisection on log10 p, which decreases with s beyond the obstacle)."""
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    lt = math.log10(target)
    for _ in range(60):
        s = 0.5 * (s_lo + s_hi)
        p = p_fast(center + s * direction, cov, center, shape)
        lp = math.log10(p) if p > 0 else -400.0
        if abs(lp - lt) < 0.15:
            break
        if lp > lt:
            s_lo = s
        else:
            s_hi = s
    return center + s * direction


def case(name, mean, cov, center, shape, note, ray=True):
    mean, cov, center, shape = (np.asarray(a, float) for a in (mean, cov, center, shape))
    values = {}
    pr = p_ruben(mean, cov, center, shape)
    if pr is not None:
        values["ruben"] = pr
    if ray or pr is None:
        values["ray"] = p_ray(mean, cov, center, shape)
    ref_method = "ruben" if "ruben" in values else "ray"
    ref = values[ref_method]
    if ref > 1e-7:
        values["imhof"] = p_imhof(mean, cov, center, shape)
    worst = max(abs(values[m] - ref) / ref for m in ("ruben", "ray") if m in values)
    if worst > MAX_DISAGREEMENT:
        sys.exit(f"{name}: gx2 methods disagree by {worst:.3e}: {values}")
    if "imhof" in values and abs(values["imhof"] - ref) / ref > IMHOF_CHECK:
        sys.exit(f"{name}: Imhof is off by more than {IMHOF_CHECK:g}: {values}")
    if ref > 1e-4:
        mc, se = monte_carlo(mean, cov, center, shape)
        if abs(mc - ref) > 5.0 * se:
            sys.exit(f"{name}: Monte Carlo {mc} +- {se} disagrees with {ref}")
    print(f"{name}: p={ref:.6e} ({ref_method}) worst disagreement {worst:.1e}", file=sys.stderr)
    return {
        "name": name,
        "note": note,
        "dim": int(mean.size),
        "mean": mean.tolist(),
        "cov": cov.ravel().tolist(),
        "center": center.tolist(),
        "shape": shape.ravel().tolist(),
        "probability": ref,
        "reference_method": ref_method,
        "all_methods": values,
        "max_rel_disagreement_ruben_ray": worst,
    }


def cases_2d():
    out = []
    # The CLI example of the issue, against a rotated ellipse.
    c_a = np.array([0.2, 0.05])
    e_a = ellipsoid([0.1, 0.05], rot2(30.0))
    cli_cov = np.array([[9e-4, 4e-4], [4e-4, 3.6e-3]])
    out.append(case("2d_cli_example", [0.0, 0.0], cli_cov, c_a, e_a, "CLI example, rotated ellipse"))

    targets = [0.5, 1e-2, 1e-4, 1e-6, 1e-9, 1e-12]
    # Covariance 0.03^2 along 75 deg, variance ratios 1, 100 and 1e4, approaching the rotated
    # ellipse from 200 deg.
    direction = [math.cos(math.radians(200.0)), math.sin(math.radians(200.0))]
    for ratio in [1.0, 1e2, 1e4]:
        cov = covariance([0.03 ** 2, 0.03 ** 2 / ratio], rot2(75.0))
        for t in targets:
            mean = place(c_a, e_a, cov, direction, t, 0.0, 2.0)
            out.append(case(f"2d_ratio{ratio:g}_p{t:g}", mean, cov, c_a, e_a,
                            f"variance ratio {ratio:g}, rotated ellipse, target p {t:g}"))
    # Thin rotated ellipse, covariance elongated across it (ratio 1e4) and along it (ratio 100).
    c_b = np.array([1.0, 0.5])
    e_b = ellipsoid([0.3, 0.03], rot2(-50.0))
    for ratio, angle in [(1e4, 40.0), (1e2, -50.0)]:
        cov = covariance([0.05 ** 2, 0.05 ** 2 / ratio], rot2(angle))
        for t in [1e-3, 1e-8, 1e-12]:
            mean = place(c_b, e_b, cov, [0.6, 0.8], t, 0.0, 3.0)
            out.append(case(f"2d_thin_ratio{ratio:g}_at{angle:g}_p{t:g}", mean, cov, c_b, e_b,
                            f"thin ellipse, variance ratio {ratio:g} at {angle:g} deg, target p {t:g}"))
    # Mean inside the obstacle.
    for ratio in [1.0, 1e2, 1e4]:
        cov = covariance([0.03 ** 2, 0.03 ** 2 / ratio], rot2(75.0))
        out.append(case(f"2d_inside_center_ratio{ratio:g}", c_a, cov, c_a, e_a,
                        f"mean at the obstacle centre, variance ratio {ratio:g}"))
        inner = c_a + 0.04 * np.array(direction)
        out.append(case(f"2d_inside_offset_ratio{ratio:g}", inner, cov, c_a, e_a,
                        f"mean inside near the boundary, variance ratio {ratio:g}"))
    # Tiny covariances (0.1 mm against a 10 cm obstacle): inside, on and near the boundary.
    for ratio in [1.0, 1e2]:
        cov = covariance([1e-4 ** 2, 1e-4 ** 2 / ratio], rot2(10.0))
        for t in [0.3, 1e-3, 1e-8, 1e-12]:
            mean = place(c_a, e_a, cov, direction, t, 0.0, 0.2)
            out.append(case(f"2d_tiny_ratio{ratio:g}_p{t:g}", mean, cov, c_a, e_a,
                            f"tiny covariance, variance ratio {ratio:g}, target p {t:g}"))
        out.append(case(f"2d_tiny_inside_ratio{ratio:g}", c_a + 0.0495 * np.array(direction), cov, c_a,
                        e_a, f"tiny covariance just inside the boundary, variance ratio {ratio:g}"))
    # A broad covariance against a small obstacle.
    cov = covariance([0.5 ** 2, 0.2 ** 2], rot2(20.0))
    for t in [1e-3, 1e-6]:
        mean = place(c_a, e_a, cov, direction, t, 0.0, 10.0)
        out.append(case(f"2d_broad_p{t:g}", mean, cov, c_a, e_a, f"broad covariance, target p {t:g}"))
    return out


def cases_3d():
    out = []
    c = np.array([0.5, -0.2, 1.0])
    e = ellipsoid([0.3, 0.2, 0.1], rot3(0.3, 0.5, 0.7))
    rc = rot3(1.0, -0.4, 0.2)
    direction = np.array([0.8, 0.3, -0.52])
    for ratio in [1.0, 1e2, 1e4]:
        cov = covariance([0.03 ** 2, 0.03 ** 2 / math.sqrt(ratio), 0.03 ** 2 / ratio], rc)
        for t in [0.3, 1e-3, 1e-6, 1e-9, 1e-12]:
            mean = place(c, e, cov, direction, t, 0.0, 2.0)
            out.append(case(f"3d_ratio{ratio:g}_p{t:g}", mean, cov, c, e,
                            f"3-D, variance ratio {ratio:g}, rotated ellipsoid, target p {t:g}"))
        out.append(case(f"3d_inside_ratio{ratio:g}", c + 0.05 * direction / np.linalg.norm(direction), cov,
                        c, e, f"3-D, mean inside, variance ratio {ratio:g}"))
    return out


def main():
    cases = cases_2d() + cases_3d()
    json.dump({
        "generator": "tests/reference/gen_risk_cases.py",
        "gx2_version": gx2.__version__,
        "quantity": "P((x-c)^T E (x-c) <= 1) for x ~ N(mean, cov); matrices row-major",
        "cases": cases,
    }, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
