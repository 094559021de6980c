"""Reference minimum-distance solvers, written independently of ``convex_nav.distance``.

They read only a shape's defining data (polygon vertices, superellipse axes and exponent, disc centres
and radii) and re-derive everything else (world half-spaces, constraint values and gradients, support
functions) here, so an error in ``convex_nav.geometry``'s derived quantities or in the compiled kernels
does not propagate into the reference.

* :func:`osqp_polygon` -- QP (25) with OSQP, set up fresh per pair, tight tolerances + polishing.
* :func:`slsqp_convex` -- problem (12) with SciPy SLSQP and analytic gradients (any shape pair).
* :func:`conic` -- problem (12) as a conic program (cvxpy + Clarabel, tight tolerances): polygons as
  linear rows, discs as norms, superellipses as p-norms; multipliers rescaled to the constraint
  scaling of ``convex_nav.geometry`` (see the function).
* :func:`polygon_dual` -- the dual program (26)-(27) (cvxpy + Clarabel) and :func:`dual_value` (27).
* :func:`shapely_distance`, :func:`polygon_penetration` (exact minimum translation distance from the
  Minkowski difference), :func:`penetration` (any convex pair, dense direction search + refinement).

cvxpy and shapely are imported lazily (they are dev extras); OSQP and SciPy are core dependencies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Ref",
    "world_halfspaces",
    "world_vertices",
    "phi",
    "grad_phi_world",
    "hess_phi_world",
    "kkt_residual",
    "support",
    "osqp_polygon",
    "slsqp_convex",
    "conic",
    "polygon_dual",
    "dual_value",
    "shapely_distance",
    "polygon_penetration",
    "penetration",
    "separation",
    "length_scale",
]


@dataclass
class Ref:
    """A reference solution: distance, witness points, multipliers in the geometry module's scaling."""

    distance: float
    point_a: np.ndarray
    point_b: np.ndarray
    multipliers_a: np.ndarray | None = None
    multipliers_b: np.ndarray | None = None
    status: str = ""


# ------------------------------------------------------------------------------------------------
# shape data -> world quantities (independent re-derivation)
# ------------------------------------------------------------------------------------------------
def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def _kind(shape) -> str:
    name = type(shape).__name__
    if hasattr(shape, "vertices"):
        return "polygon"
    if hasattr(shape, "centers"):
        return "discs"
    if hasattr(shape, "p"):
        return "superellipse"
    raise TypeError(f"unknown shape {name}")


def _body_halfspaces(shape) -> tuple[np.ndarray, np.ndarray]:
    """Unit outward normals and offsets from the vertex list (any orientation)."""
    v = np.asarray(shape.vertices, dtype=float)
    area2 = float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - v[:, 1] * np.roll(v[:, 0], -1)))
    if area2 < 0:
        v = v[::-1]
    e = np.roll(v, -1, axis=0) - v
    n = np.stack([e[:, 1], -e[:, 0]], axis=1)
    n /= np.linalg.norm(n, axis=1)[:, None]
    return n, np.einsum("ij,ij->i", n, v), v


def world_vertices(shape, pose) -> np.ndarray:
    x = np.asarray(pose, dtype=float)
    return np.asarray(shape.vertices, dtype=float) @ _rot(x[2]).T + x[:2]


def world_halfspaces(shape, pose) -> tuple[np.ndarray, np.ndarray]:
    """World rows (A, b) with ``A z <= b``, unit rows, in the *shape's own row order* (matched to
    ``shape.normals`` when the shape has them, so multipliers compare row by row)."""
    x = np.asarray(pose, dtype=float)
    n, c, _ = _body_halfspaces(shape)
    if hasattr(shape, "normals"):
        # same rows, same order as the shape's: match by normal
        order = [int(np.argmin(np.linalg.norm(n - m, axis=1))) for m in np.asarray(shape.normals)]
        n, c = n[order], c[order]
    R = _rot(x[2])
    A = n @ R.T
    return A, c + A @ x[:2]


def phi(shape, pose, z) -> np.ndarray:
    """Constraint values in the geometry module's scaling: polygon n.b - c, superellipse
    (b1/a)^p + (b2/b)^p - 1, discs |b - c_k|^2 - r_k^2."""
    x = np.asarray(pose, dtype=float)
    b = _rot(x[2]).T @ (np.asarray(z, dtype=float) - x[:2])
    k = _kind(shape)
    if k == "polygon":
        A, bb = world_halfspaces(shape, pose)
        return A @ np.asarray(z, dtype=float) - bb
    if k == "superellipse":
        return np.array([(b[0] / shape.a) ** shape.p + (b[1] / shape.b) ** shape.p - 1.0])
    c, r = np.asarray(shape.centers, dtype=float), np.asarray(shape.radii, dtype=float)
    return np.sum((b - c) ** 2, axis=1) - r**2


def grad_phi_world(shape, pose, z) -> np.ndarray:
    """World gradients (r, 2) of :func:`phi` with respect to z."""
    x = np.asarray(pose, dtype=float)
    R = _rot(x[2])
    b = R.T @ (np.asarray(z, dtype=float) - x[:2])
    k = _kind(shape)
    if k == "polygon":
        return world_halfspaces(shape, pose)[0]
    if k == "superellipse":
        p, a, bb = shape.p, shape.a, shape.b
        g = np.array([[p * b[0] ** (p - 1) / a**p, p * b[1] ** (p - 1) / bb**p]])
    else:
        g = 2.0 * (b - np.asarray(shape.centers, dtype=float))
    return g @ R.T


def hess_phi_world(shape, pose, z) -> np.ndarray:
    """World Hessians (r, 2, 2) of :func:`phi` with respect to z."""
    x = np.asarray(pose, dtype=float)
    R = _rot(x[2])
    b = R.T @ (np.asarray(z, dtype=float) - x[:2])
    k = _kind(shape)
    if k == "polygon":
        return np.zeros((len(np.asarray(shape.vertices)), 2, 2))
    if k == "superellipse":
        p, a, bb = shape.p, shape.a, shape.b
        H = np.diag([p * (p - 1) * b[0] ** (p - 2) / a**p, p * (p - 1) * b[1] ** (p - 2) / bb**p])
        return (R @ H @ R.T)[None]
    return np.broadcast_to(2.0 * np.eye(2), (len(np.asarray(shape.radii)), 2, 2)).copy()


def kkt_residual(shape_a, pose_a, shape_b, pose_b, za, zb, la, lb) -> dict:
    """Residuals of (14) at (z, lambda): stationarity (14a) for each shape, complementarity (14b),
    dual feasibility (14c) and primal feasibility (14d), each as a max-abs number."""
    za, zb = np.asarray(za, dtype=float), np.asarray(zb, dtype=float)
    la, lb = np.asarray(la, dtype=float), np.asarray(lb, dtype=float)
    pa_, pb_ = phi(shape_a, pose_a, za), phi(shape_b, pose_b, zb)
    sa = 2 * (za - zb) + la @ grad_phi_world(shape_a, pose_a, za)
    sb = 2 * (zb - za) + lb @ grad_phi_world(shape_b, pose_b, zb)
    return {
        "stationarity_a": float(np.max(np.abs(sa))),
        "stationarity_b": float(np.max(np.abs(sb))),
        "complementarity": float(max(np.max(np.abs(la * pa_)), np.max(np.abs(lb * pb_)))),
        "dual_feasibility": float(max(0.0, -min(la.min(), lb.min()))),
        "primal_feasibility": float(max(0.0, pa_.max(), pb_.max())),
    }


def _newton(shape_a, pose_a, shape_b, pose_b, za, zb, ia, ib, ma, mb, iters: int = 40):
    """Newton iteration on (14a) + (A_k = 0 for k in the active sets ia, ib); None if singular."""
    w = np.concatenate([za, zb, ma, mb])
    na, nb = len(ia), len(ib)
    I2 = np.eye(2)
    n = 4 + na + nb
    for _ in range(iters):
        a, b, la, lb = w[:2], w[2:4], w[4 : 4 + na], w[4 + na :]
        Ga = grad_phi_world(shape_a, pose_a, a)[ia]
        Gb = grad_phi_world(shape_b, pose_b, b)[ib]
        Ha = np.einsum("k,kij->ij", la, hess_phi_world(shape_a, pose_a, a)[ia])
        Hb = np.einsum("k,kij->ij", lb, hess_phi_world(shape_b, pose_b, b)[ib])
        F = np.concatenate([
            2 * (a - b) + la @ Ga,
            2 * (b - a) + lb @ Gb,
            phi(shape_a, pose_a, a)[ia],
            phi(shape_b, pose_b, b)[ib],
        ])
        J = np.zeros((n, n))
        J[:2, :2], J[:2, 2:4], J[:2, 4 : 4 + na] = 2 * I2 + Ha, -2 * I2, Ga.T
        J[2:4, :2], J[2:4, 2:4], J[2:4, 4 + na :] = -2 * I2, 2 * I2 + Hb, Gb.T
        J[4 : 4 + na, :2] = Ga
        J[4 + na :, 2:4] = Gb
        try:
            step = np.linalg.solve(J, -F)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(step)):
            return None
        w = w + step
        if np.max(np.abs(step[:4])) <= 1e-16 * (1.0 + np.max(np.abs(w[:4]))):
            break
    return w[:2], w[2:4], w[4 : 4 + na], w[4 + na :]


def _kkt_ok(shape_a, pose_a, shape_b, pose_b, a, b, la, lb, L: float) -> float:
    """A normalised KKT error (inf if a multiplier is negative or a point infeasible)."""
    r = kkt_residual(shape_a, pose_a, shape_b, pose_b, a, b, la, lb)
    if r["dual_feasibility"] > 0:
        return np.inf
    ga = np.abs(grad_phi_world(shape_a, pose_a, a)).max()
    gb = np.abs(grad_phi_world(shape_b, pose_b, b)).max()
    feas = max(np.max(phi(shape_a, pose_a, a)) / max(ga * L, 1e-300), np.max(phi(shape_b, pose_b, b)) / max(gb * L, 1e-300))
    return max(r["stationarity_a"] / L, r["stationarity_b"] / L, feas)


def _newton_polish(shape_a, pose_a, shape_b, pose_b, za, zb, la, lb, L: float):
    """Polish a conic solution by Newton on the KKT system of candidate active sets (every set of one
    or two constraints among those nearly active at the conic point); returns the first candidate that
    satisfies all of (14) to roundoff, else None."""
    from itertools import combinations

    def candidates(shape, pose, z, lam):
        v = phi(shape, pose, z)
        g = np.abs(grad_phi_world(shape, pose, z)).max(axis=1) * L
        near = np.flatnonzero((np.abs(v) <= 1e-4 * np.maximum(g, 1e-300)) | (lam > 1e-8 * max(lam.max(), 1e-300)))
        order = sorted(near, key=lambda k: -lam[k])
        sets = [c for m in (1, 2) for c in combinations(order, m)]
        return sorted(sets, key=lambda c: (len(c) != int(np.sum(lam > 1e-3 * max(lam.max(), 1e-300))), len(c)))

    best = None
    for ia in candidates(shape_a, pose_a, za, la):
        for ib in candidates(shape_b, pose_b, zb, lb):
            out = _newton(shape_a, pose_a, shape_b, pose_b, za, zb, list(ia), list(ib), la[list(ia)], lb[list(ib)])
            if out is None:
                continue
            a, b, ma, mb = out
            la2, lb2 = np.zeros_like(la), np.zeros_like(lb)
            la2[list(ia)], lb2[list(ib)] = ma, mb
            err = _kkt_ok(shape_a, pose_a, shape_b, pose_b, a, b, la2, lb2, L)
            if err <= 1e-13:
                return a, b, la2, lb2
            if best is None or err < best[0]:
                best = (err, (a, b, la2, lb2))
    if best is not None and best[0] <= 1e-11:
        return best[1]
    return None


def length_scale(shape) -> float:
    """Radius of a disc about the body origin containing the shape, from the shape's data."""
    k = _kind(shape)
    if k == "polygon":
        return float(np.max(np.linalg.norm(np.asarray(shape.vertices, dtype=float), axis=1)))
    if k == "superellipse":
        return float(math.hypot(shape.a, shape.b))
    c, r = np.asarray(shape.centers, dtype=float), np.asarray(shape.radii, dtype=float)
    return float(np.min(np.linalg.norm(c, axis=1) + r))


def _corners(c: np.ndarray, r: np.ndarray) -> np.ndarray:
    out = []
    for i in range(len(r)):
        for j in range(i + 1, len(r)):
            d = float(np.linalg.norm(c[j] - c[i]))
            if d == 0 or d > r[i] + r[j] or d < abs(r[i] - r[j]):
                continue
            a = (r[i] ** 2 - r[j] ** 2 + d * d) / (2 * d)
            h = math.sqrt(max(r[i] ** 2 - a * a, 0.0))
            e = (c[j] - c[i]) / d
            for s in (1.0, -1.0):
                q = c[i] + a * e + s * h * np.array([-e[1], e[0]])
                if np.all(np.linalg.norm(q - c, axis=1) <= r * (1 + 1e-12)):
                    out.append(q)
    return np.array(out).reshape(-1, 2)


def _support_body(shape, d: np.ndarray) -> np.ndarray:
    k = _kind(shape)
    if k == "polygon":
        v = np.asarray(shape.vertices, dtype=float)
        return v[int(np.argmax(v @ d))]
    if k == "superellipse":
        p, a, b = shape.p, shape.a, shape.b
        u = np.array([a * d[0], b * d[1]])
        q = p / (p - 1.0)
        nq = (abs(u[0]) ** q + abs(u[1]) ** q) ** (1 / q)
        y = np.sign(u) * (np.abs(u) / nq) ** (1.0 / (p - 1.0))
        return np.array([a * y[0], b * y[1]])
    c, r = np.asarray(shape.centers, dtype=float), np.asarray(shape.radii, dtype=float)
    u = d / np.linalg.norm(d)
    cand = [ck + rk * u for ck, rk in zip(c, r)]
    cand = [q for q in cand if np.all(np.linalg.norm(q - c, axis=1) <= r * (1 + 1e-12))]
    cand += list(_corners(c, r))
    return max(cand, key=lambda q: float(q @ u))


def support(shape, pose, d) -> np.ndarray:
    """World point of the shape at ``pose`` maximising d.z (re-derived here)."""
    x = np.asarray(pose, dtype=float)
    R = _rot(x[2])
    return x[:2] + R @ _support_body(shape, R.T @ np.asarray(d, dtype=float))


# ------------------------------------------------------------------------------------------------
# polygon references
# ------------------------------------------------------------------------------------------------
def shapely_distance(shape_a, pose_a, shape_b, pose_b) -> float:
    import shapely

    return float(shapely.Polygon(world_vertices(shape_a, pose_a)).distance(shapely.Polygon(world_vertices(shape_b, pose_b))))


def osqp_polygon(shape_a, pose_a, shape_b, pose_b, eps: float = 1e-10) -> Ref:
    """QP (25): min |z_a - z_b|^2 s.t. A_a z_a <= b_a, A_b z_b <= b_b, with OSQP set up fresh."""
    import osqp
    from scipy import sparse

    Aa, ba = world_halfspaces(shape_a, pose_a)
    Ab, bb = world_halfspaces(shape_b, pose_b)
    ra, rb = len(ba), len(bb)
    I2 = np.eye(2)
    P = sparse.csc_matrix(2.0 * np.block([[I2, -I2], [-I2, I2]]))
    A = np.zeros((ra + rb, 4))
    A[:ra, :2] = Aa
    A[ra:, 2:] = Ab
    u = np.concatenate([ba, bb])
    prob = osqp.OSQP()
    prob.setup(
        sparse.triu(P, format="csc"),
        np.zeros(4),
        sparse.csc_matrix(A),
        np.full(ra + rb, -np.inf),
        u,
        eps_abs=eps,
        eps_rel=eps,
        polishing=True,
        verbose=False,
        max_iter=100000,
    )
    res = prob.solve(raise_error=False)
    z = np.asarray(res.x, dtype=float)
    y = np.asarray(res.y, dtype=float)
    return Ref(
        float(np.linalg.norm(z[:2] - z[2:])),
        z[:2].copy(),
        z[2:].copy(),
        np.maximum(y[:ra], 0.0),
        np.maximum(y[ra:], 0.0),
        str(res.info.status),
    )


def polygon_penetration(shape_a, pose_a, shape_b, pose_b) -> float:
    """Exact minimum translation distance of overlapping polygons: the distance from the origin to
    the boundary of the Minkowski difference A - B (its hull's nearest facet); 0 if apart."""
    from scipy.spatial import ConvexHull

    Va, Vb = world_vertices(shape_a, pose_a), world_vertices(shape_b, pose_b)
    D = (Va[:, None, :] - Vb[None, :, :]).reshape(-1, 2)
    hull = ConvexHull(D)
    # facets: n.x + off <= 0 inside; distance of the origin to facet k is -off_k
    offs = hull.equations[:, 2]
    return float(max(0.0, np.min(-offs)))


def dual_value(Aa, ba, Ab, bb, la, lb) -> float:
    """Lambda(x, lambda) of eq. (27)."""
    g = la @ Aa
    return float(-0.25 * g @ g - la @ ba - lb @ bb)


def polygon_dual(shape_a, pose_a, shape_b, pose_b) -> tuple[float, np.ndarray, np.ndarray]:
    """The dual program (26): max Lambda s.t. lambda_a A_a + lambda_b A_b = 0, lambda >= 0."""
    import cvxpy as cp

    Aa, ba = world_halfspaces(shape_a, pose_a)
    Ab, bb = world_halfspaces(shape_b, pose_b)
    la = cp.Variable(len(ba), nonneg=True)
    lb = cp.Variable(len(bb), nonneg=True)
    obj = cp.Maximize(-0.25 * cp.sum_squares(Aa.T @ la) - ba @ la - bb @ lb)
    prob = cp.Problem(obj, [Aa.T @ la + Ab.T @ lb == 0])
    prob.solve(solver=cp.CLARABEL, **_CLARABEL)
    return float(prob.value), np.maximum(la.value, 0.0), np.maximum(lb.value, 0.0)


# ------------------------------------------------------------------------------------------------
# strictly convex / mixed references
# ------------------------------------------------------------------------------------------------
def slsqp_convex(shape_a, pose_a, shape_b, pose_b, z0=None) -> Ref:
    """Problem (12) with SciPy SLSQP: min |z_a - z_b|^2 s.t. phi_a(z_a) <= 0, phi_b(z_b) <= 0,
    analytic gradients; started from the two body origins (or ``z0``)."""
    from scipy.optimize import minimize

    xa, xb = np.asarray(pose_a, dtype=float), np.asarray(pose_b, dtype=float)
    ra = len(phi(shape_a, xa, xa[:2]))

    def f(z):
        s = z[:2] - z[2:]
        return float(s @ s)

    def df(z):
        s = z[:2] - z[2:]
        return np.concatenate([2 * s, -2 * s])

    def cons(z):
        return -np.concatenate([phi(shape_a, xa, z[:2]), phi(shape_b, xb, z[2:])])

    def dcons(z):
        ga = grad_phi_world(shape_a, xa, z[:2])
        gb = grad_phi_world(shape_b, xb, z[2:])
        J = np.zeros((ga.shape[0] + gb.shape[0], 4))
        J[: ga.shape[0], :2] = -ga
        J[ga.shape[0] :, 2:] = -gb
        return J

    start = np.concatenate([xa[:2], xb[:2]]) if z0 is None else np.asarray(z0, dtype=float)
    res = minimize(
        f,
        start,
        jac=df,
        method="SLSQP",
        constraints=[{"type": "ineq", "fun": cons, "jac": dcons}],
        options={"ftol": 1e-14, "maxiter": 500},
    )
    z = res.x
    lam = getattr(res, "multipliers", None)
    la = lb = None
    if isinstance(lam, dict) and "ineq" in lam:
        m = np.asarray(lam["ineq"], dtype=float)
        la, lb = m[:ra], m[ra:]
    return Ref(float(np.linalg.norm(z[:2] - z[2:])), z[:2].copy(), z[2:].copy(), la, lb, res.message)


_CLARABEL = dict(
    tol_gap_abs=1e-10,
    tol_gap_rel=1e-10,
    tol_feas=1e-10,
    tol_infeas_abs=1e-10,
    tol_infeas_rel=1e-10,
    tol_ktratio=1e-8,
    max_iter=500,
)


def _conic_constraints(cp, shape, pose, z, S: float):
    """cvxpy constraints for the point S z in the shape (coordinates scaled by 1/S), and per constraint
    the factor kappa_k with grad phi_k = kappa_k grad g_k on the boundary (g_k the conic form, in
    unscaled units) and the factor turning the scaled problem's multiplier into the unscaled one."""
    x = np.asarray(pose, dtype=float)
    R = _rot(x[2])
    b = R.T @ (z - x[:2] / S)  # body coordinates / S
    k = _kind(shape)
    if k == "polygon":
        A, bb = world_halfspaces(shape, pose)
        return [A @ z <= bb / S], [np.ones(len(bb))], [1.0]
    if k == "superellipse":
        # (b1/a)^p + (b2/b)^p <= 1  <=>  || (b1/a, b2/b) ||_p <= 1; grad phi = p * grad g on g = 0
        g = cp.pnorm(cp.hstack([b[0] * (S / shape.a), b[1] * (S / shape.b)]), shape.p) <= 1
        return [g], [np.array([float(shape.p)])], [S]
    c, r = np.asarray(shape.centers, dtype=float), np.asarray(shape.radii, dtype=float)
    # |b - c_k| <= r_k; grad phi = 2 r_k grad g on g = 0
    cons = [cp.norm(b - c[j] / S) <= r[j] / S for j in range(len(r))]
    return cons, [np.array([2 * r[j]]) for j in range(len(r))], [1.0] * len(r)


def conic(shape_a, pose_a, shape_b, pose_b, polish: bool = True) -> Ref:
    """Problem (12) minimising |z_a - z_b| (same minimisers) as a conic program with Clarabel, in
    coordinates scaled to the shapes' size, optionally polished by Newton on the KKT system (14)
    (re-derived constraint functions; kept only if it satisfies every KKT condition to roundoff:
    status gets ``+newton``).

    Multipliers: with mu_k the conic multipliers of g_k <= 0 and the objective |s|, stationarity reads
    s/d + sum mu_k grad g_k = 0; times 2d and with grad phi_k = kappa_k grad g_k this is (14a) for
    lambda_k = 2 d mu_k / kappa_k.
    """
    import cvxpy as cp

    S = max(length_scale(shape_a), length_scale(shape_b))
    za, zb = cp.Variable(2), cp.Variable(2)
    ca, ka, fa = _conic_constraints(cp, shape_a, pose_a, za, S)
    cb, kb, fb = _conic_constraints(cp, shape_b, pose_b, zb, S)
    prob = cp.Problem(cp.Minimize(cp.norm(za - zb)), ca + cb)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prob.solve(solver=cp.CLARABEL, **_CLARABEL)
    a, b = S * np.array(za.value), S * np.array(zb.value)
    d = float(np.linalg.norm(a - b))

    def lam(cons, kappas, factors):
        out = []
        for c, kap, f in zip(cons, kappas, factors):
            mu = np.atleast_1d(np.asarray(c.dual_value, dtype=float)) * f
            out.append(2.0 * d * np.maximum(mu, 0.0) / kap)
        return np.concatenate(out)

    la, lb = lam(ca, ka, fa), lam(cb, kb, fb)
    status = str(prob.status)
    if polish and d > 1e-9 * S:
        out = _newton_polish(shape_a, pose_a, shape_b, pose_b, a, b, la, lb, S)
        if out is not None:
            a, b, la, lb = out
            d = float(np.linalg.norm(a - b))
            status += "+newton"
    return Ref(d, a, b, la, lb, status)


def separation(shape_a, pose_a, shape_b, pose_b, u0, window: float = 0.05) -> float:
    """max_psi f(psi), f = min_B u.b - max_A u.a over directions within ``window`` rad of u0.

    For convex sets the distance is max_u f(u) (separating hyperplanes), and at the maximiser f is
    insensitive to direction errors to first order, so this certifies the distance to roundoff even
    where the witness points are ill-conditioned (flat superellipse tips). Support functions are the
    ones re-derived here."""
    from scipy.optimize import minimize_scalar

    def negf(t):
        u = np.array([math.cos(t), math.sin(t)])
        return -float(u @ support(shape_b, pose_b, -u) - u @ support(shape_a, pose_a, u))

    t0 = math.atan2(u0[1], u0[0])
    r = minimize_scalar(negf, bounds=(t0 - window, t0 + window), method="bounded", options={"xatol": 1e-15, "maxiter": 500})
    return max(-float(r.fun), -negf(t0))


def penetration(shape_a, pose_a, shape_b, pose_b, samples: int = 2048) -> float:
    """Minimum translation distance min_u (h_A(u) + h_B(-u)) (0 when apart), by a dense search over
    directions and a bounded scalar refinement around every local minimum of the sample."""
    from scipy.optimize import minimize_scalar

    def g(t):
        u = np.array([math.cos(t), math.sin(t)])
        return float(u @ support(shape_a, pose_a, u) - u @ support(shape_b, pose_b, -u))

    ts = np.linspace(0, 2 * np.pi, samples, endpoint=False)
    vals = np.array([g(t) for t in ts])
    h = ts[1] - ts[0]
    best = float(np.min(vals))
    for i in np.flatnonzero((vals <= np.roll(vals, 1)) & (vals <= np.roll(vals, -1))):
        r = minimize_scalar(g, bounds=(ts[i] - h, ts[i] + h), method="bounded", options={"xatol": 1e-13})
        best = min(best, float(r.fun))
    return max(0.0, best)


# ------------------------------------------------------------------------------------------------
# exact signed distance from the support functions (any pair), and its high-precision check
# ------------------------------------------------------------------------------------------------
def _sep_and_slope(shape_a, pose_a, shape_b, pose_b, t: float) -> tuple[float, float]:
    """f(psi) = min_B u.b - max_A u.a and f'(psi) = t.(s_B(-u) - s_A(u)) (u = (cos, sin) psi, t its
    normal), from the re-derived support functions."""
    u = np.array([math.cos(t), math.sin(t)])
    a = support(shape_a, pose_a, u)
    b = support(shape_b, pose_b, -u)
    d = b - a
    return float(u @ d), float(-u[1] * d[0] + u[0] * d[1])


def signed_distance(shape_a, pose_a, shape_b, pose_b, grid: int = 720) -> tuple[float, float]:
    """(max_psi f(psi), psi*): the distance when the sets are apart, minus the penetration depth when
    they overlap (f is the separation along u; sup over directions = signed distance for convex sets).

    f' is evaluated on ``grid`` directions and every down-crossing of f' (a local maximum of f between
    two neighbours) is solved by Brent's method; f is evaluated there. f' is continuous except at
    polygon kinks, where its jump from + to - is the maximum itself, so the root solve is exact to
    roundoff in psi and f, flat at its maximum, to roundoff in value."""
    from scipy.optimize import brentq

    ts = np.linspace(-math.pi, math.pi, grid + 1)
    fg = [_sep_and_slope(shape_a, pose_a, shape_b, pose_b, t) for t in ts]
    g = lambda t: _sep_and_slope(shape_a, pose_a, shape_b, pose_b, t)[1]  # noqa: E731
    best, best_t = -math.inf, 0.0
    for i in range(grid):
        cands = [ts[i]]
        if fg[i][1] > 0 >= fg[i + 1][1]:
            cands.append(ts[i + 1] if fg[i + 1][1] == 0 else
                         brentq(g, ts[i], ts[i + 1], xtol=1e-16, rtol=4 * np.finfo(float).eps, maxiter=200))
        for t in cands:
            f = _sep_and_slope(shape_a, pose_a, shape_b, pose_b, t)[0]
            if f > best:
                best, best_t = f, float(t)
    return best, best_t


def signed_distance_mp(shape_a, pose_a, shape_b, pose_b, psi0: float, dps: int = 50) -> float:
    """max_psi f(psi) near psi0 in ``dps``-digit arithmetic (mpmath): the shapes' defining data are
    taken as exact binary numbers, supports re-derived in high precision (disc corners recomputed), and
    the maximum polished by a golden-section search in a window of 1e-6 rad around psi0 (exact for a
    smooth maximum and for a kink alike)."""
    import mpmath as mp

    mp.mp.dps = dps

    def sup_body(shape, d):
        k = _kind(shape)
        if k == "polygon":
            vs = [(mp.mpf(float(x)), mp.mpf(float(y))) for x, y in np.asarray(shape.vertices)]
            return max(vs, key=lambda v: v[0] * d[0] + v[1] * d[1])
        if k == "superellipse":
            p, a, b = int(shape.p), mp.mpf(float(shape.a)), mp.mpf(float(shape.b))
            ux, uy = a * d[0], b * d[1]
            q = mp.mpf(p) / (p - 1)
            nq = (abs(ux) ** q + abs(uy) ** q) ** (1 / q)
            e = mp.mpf(1) / (p - 1)
            return (a * mp.sign(ux) * (abs(ux) / nq) ** e, b * mp.sign(uy) * (abs(uy) / nq) ** e)
        cs = [(mp.mpf(float(x)), mp.mpf(float(y))) for x, y in np.asarray(shape.centers)]
        rs = [mp.mpf(float(r)) for r in np.asarray(shape.radii)]
        n = mp.sqrt(d[0] ** 2 + d[1] ** 2)
        u = (d[0] / n, d[1] / n)
        tol = mp.mpf(10) ** (-dps + 10) * max(rs)
        cand = []
        for (cx, cy), r in zip(cs, rs):
            p = (cx + r * u[0], cy + r * u[1])
            if all(mp.sqrt((p[0] - x) ** 2 + (p[1] - y) ** 2) <= rr + tol for (x, y), rr in zip(cs, rs)):
                cand.append(p)
        for i in range(len(rs)):
            for j in range(i + 1, len(rs)):
                (x1, y1), (x2, y2) = cs[i], cs[j]
                dd = mp.sqrt((x2 - x1) ** 2 + (y2 - y1) ** 2)
                if dd == 0 or dd > rs[i] + rs[j] or dd < abs(rs[i] - rs[j]):
                    continue
                a = (rs[i] ** 2 - rs[j] ** 2 + dd * dd) / (2 * dd)
                hh = mp.sqrt(max(rs[i] ** 2 - a * a, 0))
                ex, ey = (x2 - x1) / dd, (y2 - y1) / dd
                for sgn in (1, -1):
                    p = (x1 + a * ex - sgn * hh * ey, y1 + a * ey + sgn * hh * ex)
                    if all(mp.sqrt((p[0] - x) ** 2 + (p[1] - y) ** 2) <= rr + tol for (x, y), rr in zip(cs, rs)):
                        cand.append(p)
        return max(cand, key=lambda v: v[0] * u[0] + v[1] * u[1])

    def sup(shape, pose, d):
        px, py, th = (mp.mpf(float(v)) for v in pose)
        c, s = mp.cos(th), mp.sin(th)
        bx, by = sup_body(shape, (c * d[0] + s * d[1], -s * d[0] + c * d[1]))
        return (px + c * bx - s * by, py + s * bx + c * by)

    def f(t):
        u = (mp.cos(t), mp.sin(t))
        a = sup(shape_a, pose_a, u)
        b = sup(shape_b, pose_b, (-u[0], -u[1]))
        return u[0] * (b[0] - a[0]) + u[1] * (b[1] - a[1])

    lo, hi = mp.mpf(psi0) - mp.mpf("1e-6"), mp.mpf(psi0) + mp.mpf("1e-6")
    g = (mp.sqrt(5) - 1) / 2
    m1, m2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1, f2 = f(m1), f(m2)
    for _ in range(160):
        if f1 > f2:
            hi, m2, f2 = m2, m1, f1
            m1 = hi - g * (hi - lo)
            f1 = f(m1)
        else:
            lo, m1, f1 = m1, m2, f2
            m2 = lo + g * (hi - lo)
            f2 = f(m2)
    return float(max(f1, f2, f(mp.mpf(psi0))))
