"""The broad phase's certificates, compiled: is a configuration certainly collision free, or
certainly colliding, and if neither, what is left for PyBullet?

First the quick tests of :class:`~.broad_phase.BroadPhase`'s geometry: no obstacle sphere
within its radius of an obstacle's box or the ground, the upper arm, forearm and wrist_1
above the base's top (their support tables), and no self-pair spheres overlapping. In numpy
(the tests' reference, ``dgbench/calibration/broad_phase_numpy.py``) they cost about 40 us a
configuration (dozens of small array operations); here they are one compiled loop nest with
early exits, about a microsecond, and a conservative certificate either way.

Where the quick tests leave a (link, obstacle) pair or a self pair, :func:`_gjk` bounds the
exact distance between the link's hull and the obstacle's box (or the other hull) from below
by GJK's best separating axis, and certifies the pair free beyond the margins PyBullet adds
and a thin band (measured: broad_phase.HULL_GAP); and from above by a pair of points, which certifies a
contact where PyBullet's measured margins make one certain (a mesh link and a box's or a
cylinder's core, broad_phase.OBSTACLE_CORE; the forearm and a wrist link,
broad_phase.CERTAIN_SELF_CONTACT). On real episodes' checks that leaves 1.3 % of them to
PyBullet instead of 8 %, for a few microseconds each instead of PyBullet's 150 to 200. For
those, the same call records the pairs, self pairs and ground links that no certificate
decided (``rec``, laid out by :func:`record_size`), and PyBullet tests only them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..kinematics import HALF_PI, chain

TABLE_SIZE = 4096  # as broad_phase._TABLE_SIZE


@njit(cache=True, nogil=True)
def _cell(angle, m):
    return int(math.floor((angle + math.pi) * (m / (2 * math.pi)))) % m


FREE, COLLIDING, UNDECIDED = 1, -1, 0


@njit(cache=True, nogil=True)
def _lowest(F, r0, v0, v1, verts):
    """The lowest height of verts[v0:v1] carried by the frame whose pose is F[r0:r0 + 3]."""
    low = 1e300
    for v in range(v0, v1):
        z = F[r0 + 2, 0] * verts[v, 0] + F[r0 + 2, 1] * verts[v, 1] + F[r0 + 2, 2] * verts[v, 2] + F[r0 + 2, 3]
        if z < low:
            low = z
    return low


@njit(cache=True, nogil=True)
def _corner_inside(F, r0, M, b, hx, hy, hz, f0, f1, facets, depth):
    """Whether a corner of box b lies deeper than ``depth`` inside the hull facets[f0:f1]
    (carried by the frame whose pose in S is F[r0:r0 + 3])."""
    for corner in range(8):
        lx = hx if corner & 1 else -hx
        ly = hy if corner & 2 else -hy
        lz = hz if corner & 4 else -hz
        # box frame -> S: x = R^T (local - t); S -> carrier: y = A^T (x - o)
        x0 = M[b, 0, 0] * (lx - M[b, 0, 3]) + M[b, 1, 0] * (ly - M[b, 1, 3]) + M[b, 2, 0] * (lz - M[b, 2, 3]) - F[r0, 3]
        x1 = M[b, 0, 1] * (lx - M[b, 0, 3]) + M[b, 1, 1] * (ly - M[b, 1, 3]) + M[b, 2, 1] * (lz - M[b, 2, 3]) - F[r0 + 1, 3]
        x2 = M[b, 0, 2] * (lx - M[b, 0, 3]) + M[b, 1, 2] * (ly - M[b, 1, 3]) + M[b, 2, 2] * (lz - M[b, 2, 3]) - F[r0 + 2, 3]
        y0 = F[r0, 0] * x0 + F[r0 + 1, 0] * x1 + F[r0 + 2, 0] * x2
        y1 = F[r0, 1] * x0 + F[r0 + 1, 1] * x1 + F[r0 + 2, 1] * x2
        y2 = F[r0, 2] * x0 + F[r0 + 1, 2] * x1 + F[r0 + 2, 2] * x2
        if _inside(y0, y1, y2, f0, f1, facets, depth):
            return True
    return False


@njit(cache=True, nogil=True)
def _inside(x, y, z, f0, f1, facets, depth):
    """Whether the point lies deeper than ``depth`` inside the hull facets[f0:f1]."""
    for g in range(f0, f1):
        if facets[g, 0] * x + facets[g, 1] * y + facets[g, 2] * z + facets[g, 3] > -depth:
            return False
    return True


@njit(cache=True, nogil=True)
def _relative(F, fa, fb, R):
    """Fill R (3, 4) with frame fb's coordinates -> frame fa's (rotation R[:, :3], then the
    translation R[:, 3]), both carried in S by F."""
    ra, rb = 3 * fa, 3 * fb
    for i in range(3):
        for j in range(3):
            R[i, j] = F[ra, i] * F[rb, j] + F[ra + 1, i] * F[rb + 1, j] + F[ra + 2, i] * F[rb + 2, j]
        R[i, 3] = F[ra, i] * (F[rb, 3] - F[ra, 3]) + F[ra + 1, i] * (F[rb + 1, 3] - F[ra + 1, 3]) + F[ra + 2, i] * (F[rb + 2, 3] - F[ra + 2, 3])


@njit(cache=True, nogil=True)
def _points_inside(F, fa, fb, v0, v1, verts, f0, f1, facets, depth, R):
    """Whether a point of verts[v0:v1] (carried by fb) lies deeper than ``depth`` inside the
    hull facets[f0:f1] (carried by fa). R (3, 4): scratch."""
    _relative(F, fa, fb, R)
    for v in range(v0, v1):
        x, y, z = verts[v, 0], verts[v, 1], verts[v, 2]
        px = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + R[0, 3]
        py = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + R[1, 3]
        pz = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + R[2, 3]
        if _inside(px, py, pz, f0, f1, facets, depth):
            return True
    return False


@njit(cache=True, nogil=True)
def _hulls_apart(F, fa, fb, v0, v1, verts, d0, d1, dirs, support, gap, R, P):
    """Whether the hull of verts[v0:v1] (carried by frame fb) lies more than ``gap`` beyond
    the support plane of another link (carried by fa) along one of dirs[d0:d1] (fa's frame).
    R (3, 4), P (at least v1 - v0, 3): scratch."""
    _relative(F, fa, fb, R)
    n = v1 - v0
    for v in range(n):
        x, y, z = verts[v0 + v, 0], verts[v0 + v, 1], verts[v0 + v, 2]
        for i in range(3):
            P[v, i] = R[i, 0] * x + R[i, 1] * y + R[i, 2] * z + R[i, 3]
    for d in range(d0, d1):
        nx, ny, nz = dirs[d, 0], dirs[d, 1], dirs[d, 2]
        # The lowest h exceeds the bound exactly when no h is at or below it: stop at the
        # first one that is (the same h, so the same answer as taking the minimum first).
        bound = support[d] + gap
        apart = True
        for v in range(n):
            if P[v, 0] * nx + P[v, 1] * ny + P[v, 2] * nz <= bound:
                apart = False
                break
        if apart:
            return True
    return False


@njit(cache=True, nogil=True)
def _box_beyond_support(F, r0, M, b, hx, hy, hz, d0, d1, dirs, support, gap, B):
    """Whether box b lies more than ``gap`` beyond the link's support plane along one of the
    directions dirs[d0:d1] (in the carrier frame whose pose in S is F[r0:r0 + 3]). B (4, 3):
    scratch."""
    # The box in S: x = R^T (local - t), R = M[b, :, :3], t = M[b, :, 3]; then in the carrier
    # frame y = A^T (x - o), A = F[r0:r0 + 3, :3], o = F[r0:r0 + 3, 3].
    xc0 = -(M[b, 0, 0] * M[b, 0, 3] + M[b, 1, 0] * M[b, 1, 3] + M[b, 2, 0] * M[b, 2, 3]) - F[r0, 3]
    xc1 = -(M[b, 0, 1] * M[b, 0, 3] + M[b, 1, 1] * M[b, 1, 3] + M[b, 2, 1] * M[b, 2, 3]) - F[r0 + 1, 3]
    xc2 = -(M[b, 0, 2] * M[b, 0, 3] + M[b, 1, 2] * M[b, 1, 3] + M[b, 2, 2] * M[b, 2, 3]) - F[r0 + 2, 3]
    for j in range(3):  # B[0]: the box's centre in the carrier frame, B[1 + i]: its axis i
        B[0, j] = F[r0, j] * xc0 + F[r0 + 1, j] * xc1 + F[r0 + 2, j] * xc2
        for i in range(3):
            B[1 + i, j] = F[r0, j] * M[b, i, 0] + F[r0 + 1, j] * M[b, i, 1] + F[r0 + 2, j] * M[b, i, 2]
    for d in range(d0, d1):
        nx, ny, nz = dirs[d, 0], dirs[d, 1], dirs[d, 2]
        low = B[0, 0] * nx + B[0, 1] * ny + B[0, 2] * nz
        low -= hx * abs(B[1, 0] * nx + B[1, 1] * ny + B[1, 2] * nz)
        low -= hy * abs(B[2, 0] * nx + B[2, 1] * ny + B[2, 2] * nz)
        low -= hz * abs(B[3, 0] * nx + B[3, 1] * ny + B[3, 2] * nz)
        if low > support[d] + gap:
            return True
    return False


@njit(cache=True, nogil=True)
def _affine_min(W, mask, out, idx, E, G, r, mu):
    """The point of the affine hull of the simplex points W[i] (i in mask, a bit set) nearest
    the origin, into out (3,), when its barycentric weights are all positive; else False.
    idx (4,) int, E, G (3, 3), r, mu (3,): scratch, of which only what this call writes is read."""
    s = 0
    for i in range(4):
        if mask & (1 << i):
            idx[s] = i
            s += 1
    y0 = idx[0]
    if s == 1:
        for j in range(3):
            out[j] = W[y0, j]
        return True
    # weights of the points after the first: mu solves (E^T E) mu = -E^T y0, E = (y_i - y0)
    for c in range(s - 1):
        for j in range(3):
            E[c, j] = W[idx[c + 1], j] - W[y0, j]
    for a in range(s - 1):
        r[a] = -(E[a, 0] * W[y0, 0] + E[a, 1] * W[y0, 1] + E[a, 2] * W[y0, 2])
        for b in range(s - 1):
            G[a, b] = E[a, 0] * E[b, 0] + E[a, 1] * E[b, 1] + E[a, 2] * E[b, 2]
    if s == 2:
        if not G[0, 0] > 1e-30:
            return False
        mu[0] = r[0] / G[0, 0]
    elif s == 3:
        det = G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0]
        if not det > 1e-12 * G[0, 0] * G[1, 1] or det <= 0.0:
            return False
        mu[0] = (r[0] * G[1, 1] - G[0, 1] * r[1]) / det
        mu[1] = (G[0, 0] * r[1] - r[0] * G[1, 0]) / det
    else:
        det = (G[0, 0] * (G[1, 1] * G[2, 2] - G[1, 2] * G[2, 1]) - G[0, 1] * (G[1, 0] * G[2, 2] - G[1, 2] * G[2, 0])
               + G[0, 2] * (G[1, 0] * G[2, 1] - G[1, 1] * G[2, 0]))
        if not det > 1e-12 * G[0, 0] * G[1, 1] * G[2, 2] or det <= 0.0:
            return False
        mu[0] = (r[0] * (G[1, 1] * G[2, 2] - G[1, 2] * G[2, 1]) - G[0, 1] * (r[1] * G[2, 2] - G[1, 2] * r[2])
                 + G[0, 2] * (r[1] * G[2, 1] - G[1, 1] * r[2])) / det
        mu[1] = (G[0, 0] * (r[1] * G[2, 2] - G[1, 2] * r[2]) - r[0] * (G[1, 0] * G[2, 2] - G[1, 2] * G[2, 0])
                 + G[0, 2] * (G[1, 0] * r[2] - r[1] * G[2, 0])) / det
        mu[2] = (G[0, 0] * (G[1, 1] * r[2] - r[1] * G[2, 1]) - G[0, 1] * (G[1, 0] * r[2] - r[1] * G[2, 0])
                 + r[0] * (G[1, 0] * G[2, 1] - G[1, 1] * G[2, 0])) / det
    lam0 = 1.0
    for c in range(s - 1):
        if not mu[c] > 0.0:
            return False
        lam0 -= mu[c]
    if not lam0 > 0.0:
        return False
    for j in range(3):
        out[j] = W[y0, j]
        for c in range(s - 1):
            out[j] += mu[c] * E[c, j]
    return True


@njit(cache=True, nogil=True)
def _gjk(A, Bp, mode, hx, hy, hz, certify, give_up, tolerance, W):
    """(lower, upper): bounds on the distance between the hull of the points A (n, 3) and a
    convex set B in the same frame: mode 0 the box |x| <= hx, |y| <= hy, |z| <= hz; mode 1
    the cylinder x^2 + y^2 <= hx^2, |z| <= hz; mode 2 the hull of the points Bp (m, 3).

    GJK on the Minkowski difference A - B picks the directions; ``lower`` is the best of
    their separating-axis bounds, min over A of u.a - max over B of u.b for a unit u, each
    exact (the supports are computed on the points and the box or cylinder themselves), so
    it is a lower bound whether GJK converged or not. ``upper`` is the length of a point of
    A - B (GJK's current one): the distance is at most that. Stops when lower > certify,
    upper <= give_up, or upper - lower <= tolerance. W (4, 3): scratch (the simplex).
    """
    n = A.shape[0]
    # a first point of A - B: A's first point minus the box's (the cylinder's) centre or B's first point
    vx, vy, vz = A[0, 0], A[0, 1], A[0, 2]
    if mode == 2:
        vx, vy, vz = vx - Bp[0, 0], vy - Bp[0, 1], vz - Bp[0, 2]
    lower = -1e300
    upper = 1e300
    k = 0
    best = np.empty(3)
    trial = np.empty(3)
    kept = np.empty((4, 3))
    idx, E, G, r, mu = np.empty(4, dtype=np.int64), np.empty((3, 3)), np.empty((3, 3)), np.empty(3), np.empty(3)
    for _ in range(64):
        vv = vx * vx + vy * vy + vz * vz
        upper = math.sqrt(vv)
        if upper <= give_up or upper == 0.0:
            return lower, upper
        # w = support of A - B along -v: A's point lowest along v, B's highest
        ia, amin = 0, 1e300
        for i in range(n):
            h = A[i, 0] * vx + A[i, 1] * vy + A[i, 2] * vz
            if h < amin:
                ia, amin = i, h
        if mode == 0:
            bx = hx if vx > 0.0 else -hx
            by = hy if vy > 0.0 else -hy
            bz = hz if vz > 0.0 else -hz
            bmax = hx * abs(vx) + hy * abs(vy) + hz * abs(vz)
        elif mode == 1:
            rho = math.sqrt(vx * vx + vy * vy)
            bx = hx * vx / rho if rho > 0.0 else 0.0
            by = hx * vy / rho if rho > 0.0 else 0.0
            bz = hz if vz > 0.0 else -hz
            bmax = hx * rho + hz * abs(vz)
        else:
            ib, bmax = 0, -1e300
            for i in range(Bp.shape[0]):
                h = Bp[i, 0] * vx + Bp[i, 1] * vy + Bp[i, 2] * vz
                if h > bmax:
                    ib, bmax = i, h
            bx, by, bz = Bp[ib, 0], Bp[ib, 1], Bp[ib, 2]
        low = (amin - bmax) / upper
        if low > lower:
            lower = low
        if lower > certify or upper - lower <= tolerance:
            return lower, upper
        W[k, 0], W[k, 1], W[k, 2] = A[ia, 0] - bx, A[ia, 1] - by, A[ia, 2] - bz
        k += 1
        # the simplex's point nearest the origin, over all its faces; keep that face
        bestn, bestmask = 1e300, 0
        for mask in range(1, 1 << k):
            if _affine_min(W, mask, trial, idx, E, G, r, mu):
                d = trial[0] * trial[0] + trial[1] * trial[1] + trial[2] * trial[2]
                if d < bestn:
                    bestn, bestmask = d, mask
                    best[0], best[1], best[2] = trial[0], trial[1], trial[2]
        if bestn >= vv and k > 1:  # no progress (v was a point of this simplex): converged as far as rounding allows
            return lower, upper
        j = 0
        for i in range(k):
            if bestmask & (1 << i):
                kept[j, 0], kept[j, 1], kept[j, 2] = W[i, 0], W[i, 1], W[i, 2]
                j += 1
        for i in range(j):
            W[i, 0], W[i, 1], W[i, 2] = kept[i, 0], kept[i, 1], kept[i, 2]
        k = j
        vx, vy, vz = best[0], best[1], best[2]
        if k == 4:  # the origin inside the tetrahedron: the sets overlap
            return lower, 0.0
    return lower, upper


# _classify's parts. Compiled into it (inline="always": numba's own inlining, before reference
# counting): as calls, each array a part takes would cost an atomic increment and decrement of
# its reference count every configuration, some 70 in all, 10 to 15 % of a free configuration's
# time (benchmarks/kernel.py). LLVM inlined them either way, and there is no fastmath: the
# arithmetic is the same instructions. Even inlined, the loop over the (link, box) pairs as a
# part (18 arrays) cost 2 %: it stays in _classify. A part takes fewer than 30 arguments
# (Python 3.11 passes more as *args, which numba's inlining refuses).
@njit(cache=True, nogil=True, inline="always")
def _over_base(q, F, table_frames, tables, above_base, link_frame, vstart, verts, ground_tolerance, nb, rec):
    """The support tables' test: FREE when each table frame (upper arm, forearm, wrist_1) is
    above ``above_base``; else UNDECIDED (PyBullet's to test; the frame recorded, and its links
    near the ground as ground pairs), or COLLIDING when one of those links is below the ground."""
    H = HALF_PI
    a2 = H + q[1]
    a3 = a2 + q[2]
    m = tables.shape[1]
    verdict = FREE
    for t in range(table_frames.shape[0]):
        f = table_frames[t]
        angle = a2 if f == 2 else (a3 if f == 3 else a3 + H + q[3])
        if not F[3 * f + 2, 3] - tables[t, _cell(angle, m)] > above_base:
            verdict = UNDECIDED  # the plane over the base does not separate: PyBullet's to test
            for l in range(link_frame.shape[0]):  # but the frame's links may be below the ground
                if link_frame[l] == f:
                    low = _lowest(F, 3 * f, vstart[l], vstart[l + 1], verts)
                    if low < -ground_tolerance:
                        return COLLIDING
                    if rec is not None and low <= ground_tolerance:
                        rec[l * nb + nb - 1] = 1
            if rec is not None:
                rec[rec.shape[0] - 8 + f] = 1
    return verdict


@njit(cache=True, nogil=True, inline="always")
def _boxes(q0, obs_h, M):
    """M[b]: S coordinates -> box b's frame (obs_h composed with the turn by q0 about z)."""
    c, s1 = math.cos(q0), math.sin(q0)
    for b in range(M.shape[0]):
        for i in range(3):
            row = 3 * b + i
            h0, h1 = obs_h[row, 0], obs_h[row, 1]
            M[b, i, 0] = h0 * c + h1 * s1
            M[b, i, 1] = -h0 * s1 + h1 * c
            M[b, i, 2] = obs_h[row, 2]
            M[b, i, 3] = obs_h[row, 3]


@njit(cache=True, nogil=True, inline="always")
def _near(F, M, W, n_links, obs, obs_link, obs_ground, obs_r2, obs_half, frame, bound_centre, bound_r2):
    """near (L, O + 1): whether a sphere of link l comes within its radius of box b (the
    ground last, tested with the spheres of obs_ground only); W: the spheres in S."""
    nb = M.shape[0]
    near = np.zeros((n_links, nb), dtype=np.bool_)
    nf = bound_r2.shape[0]
    BW = np.empty((nf, 3))  # the frames' balls' centres in S
    for f in range(nf):
        r = 3 * f
        cx, cy, cz = bound_centre[f, 0], bound_centre[f, 1], bound_centre[f, 2]
        for i in range(3):
            BW[f, i] = F[r + i, 0] * cx + F[r + i, 1] * cy + F[r + i, 2] * cz + F[r + i, 3]
    far = np.empty(nf, dtype=np.bool_)
    for b in range(nb):
        # A frame's ball farther than its radius (plus 1 um, bound_r2) from the box: each of
        # its spheres is farther than its own radius plus 1 um (the distance to a box changes
        # no faster than the point moves), far beyond rounding, so its test below fails.
        for f in range(nf):
            d2 = 0.0
            for i in range(3):
                local = M[b, i, 0] * BW[f, 0] + M[b, i, 1] * BW[f, 1] + M[b, i, 2] * BW[f, 2] + M[b, i, 3]
                e = abs(local) - obs_half[3 * b + i]
                if e > 0.0:
                    d2 += e * e
            far[f] = d2 > bound_r2[f]
        for j in range(obs.shape[0]):
            sp = obs[j]
            l = obs_link[j]
            if near[l, b] or (b == nb - 1 and not obs_ground[j]) or far[frame[sp]]:
                continue
            d2 = 0.0
            for i in range(3):
                local = M[b, i, 0] * W[sp, 0] + M[b, i, 1] * W[sp, 1] + M[b, i, 2] * W[sp, 2] + M[b, i, 3]
                e = abs(local) - obs_half[3 * b + i]
                if e > 0.0:
                    d2 += e * e
            if d2 <= obs_r2[j]:
                near[l, b] = True
    return near


@njit(cache=True, nogil=True, inline="always")
def _vertices_in_box(F, r0, M, b, kind, hx, hy, hz, v0, v1, verts, gap, depth, P):
    """Link vertices verts[v0:v1] (carried by the frame whose pose in S is F[r0:r0 + 3]) against
    box b: COLLIDING when one lies deeper than ``depth`` inside the box or the cylinder, FREE
    when all lie more than ``gap`` beyond one of the box's face planes, else UNDECIDED, with
    the vertices in the box's frame in P[:v1 - v0]."""
    lo0, lo1, lo2 = 1e300, 1e300, 1e300
    hi0, hi1, hi2 = -1e300, -1e300, -1e300
    for v in range(v0, v1):
        px = F[r0, 0] * verts[v, 0] + F[r0, 1] * verts[v, 1] + F[r0, 2] * verts[v, 2] + F[r0, 3]
        py = F[r0 + 1, 0] * verts[v, 0] + F[r0 + 1, 1] * verts[v, 1] + F[r0 + 1, 2] * verts[v, 2] + F[r0 + 1, 3]
        pz = F[r0 + 2, 0] * verts[v, 0] + F[r0 + 2, 1] * verts[v, 1] + F[r0 + 2, 2] * verts[v, 2] + F[r0 + 2, 3]
        x = M[b, 0, 0] * px + M[b, 0, 1] * py + M[b, 0, 2] * pz + M[b, 0, 3]
        y = M[b, 1, 0] * px + M[b, 1, 1] * py + M[b, 1, 2] * pz + M[b, 1, 3]
        z = M[b, 2, 0] * px + M[b, 2, 1] * py + M[b, 2, 2] * pz + M[b, 2, 3]
        if kind == 0:
            if abs(x) < hx - depth and abs(y) < hy - depth and abs(z) < hz - depth:
                return COLLIDING
        elif kind == 1:
            rr = hx - depth
            if rr > 0.0 and x * x + y * y < rr * rr and abs(z) < hz - depth:
                return COLLIDING
        lo0, hi0 = min(lo0, x), max(hi0, x)
        lo1, hi1 = min(lo1, y), max(hi1, y)
        lo2, hi2 = min(lo2, z), max(hi2, z)
        P[v - v0, 0], P[v - v0, 1], P[v - v0, 2] = x, y, z
    separated = (lo0 > hx + gap or hi0 < -hx - gap or lo1 > hy + gap or hi1 < -hy - gap
                 or lo2 > hz + gap or hi2 < -hz - gap)
    return FREE if separated else UNDECIDED


@njit(cache=True, nogil=True, inline="always")
def _hull_pair(F, la, lb, arm, link_frame, vstart, verts, dstart, dirs, support, fstart, facets, top_margin, depth,
               hull_self_gap, self_contact_gap, R, P, S):
    """FREE (apart), COLLIDING or UNDECIDED for the hulls of links la and lb (see
    :func:`_classify`); ``arm``: a pair whose contact GJK may certify (the forearm against
    wrist_2 or wrist_3)."""
    fa, fb = link_frame[la], link_frame[lb]
    apart = (_hulls_apart(F, fa, fb, vstart[lb], vstart[lb + 1], verts, dstart[la], dstart[la + 1],
                          dirs, support, top_margin, R, P)
             or _hulls_apart(F, fb, fa, vstart[la], vstart[la + 1], verts, dstart[lb], dstart[lb + 1],
                             dirs, support, top_margin, R, P))
    if apart:
        return FREE
    if (_points_inside(F, fa, fb, vstart[lb], vstart[lb + 1], verts, fstart[la], fstart[la + 1], facets, depth, R)
            or _points_inside(F, fb, fa, vstart[la], vstart[la + 1], verts, fstart[lb], fstart[lb + 1], facets, depth, R)):
        return COLLIDING  # a point of one hull deep inside the other: they overlap
    # Both support tests ran: P holds la's points in fb's frame, where lb's are.
    # GJK's separating axis certifies the hulls apart beyond hull_self_gap; for the
    # forearm against wrist_2 or wrist_3, points closer than self_contact_gap certify a contact.
    lower, upper = _gjk(P[:vstart[la + 1] - vstart[la]], verts[vstart[lb]:vstart[lb + 1]], 2, 0.0, 0.0, 0.0,
                        hull_self_gap, self_contact_gap if arm else hull_self_gap, 0.0, S)
    if arm and upper <= self_contact_gap:
        return COLLIDING
    return FREE if lower > hull_self_gap else UNDECIDED


@njit(cache=True, nogil=True)
def _classify(q, centre, frame, obs, obs_link, obs_ground, obs_r2, obs_h, obs_half, kinds, link_frame, vstart, verts, dstart, dirs, support, sphere_link, fstart, facets,
             self_a, self_b, self_r2, pair_plane, table_frames, tables, above_base, forearm_top, wrist_z,
             wrist_table, wrist_tables, top_margin, gap, depth, ground_tolerance, self_contact_gap, contact_frames, mesh_link,
             contact_gap, core, hull_gap, hull_self_gap, bound_centre, bound_r2, rec):
    """FREE, COLLIDING or UNDECIDED for q (6,), by certificates that PyBullet's answer agrees with.

    Spheres (centre (S, 3) in their carrier frames, frame (S,)); obs (So,): the spheres tested
    against obstacles and the ground, with their link positions (obs_link), whether the
    ground test uses them (obs_ground: not for the table frames) and their squared radii
    (obs_r2); obs_h (3 (O + 1), 4) maps
    world points to the obstacles' boxes, the ground's box last, obs_half (3 (O + 1),) their
    half extents, kinds (O,) 0 box, 1 cylinder, 2 trapezoid prism (its bounding box);
    link_frame (L,), vstart (L + 1,), verts (V, 3): each link's collision vertices in its
    carrier frame, and dstart (L + 1,), dirs (D, 3), support (D,): unit directions in that
    frame with the hull's support value (largest vertex coordinate) along each; sphere_link
    (S,): each sphere's link; fstart (L + 1,), facets (G, 4): each hull's faces (unit outward normal n, offset d: inside n.x + d <= 0); self sphere pairs (self_a, self_b, self_r2) and their forearm planes
    (pair_plane); the support tables of the upper arm, forearm and wrist_1 (table_frames (T,),
    tables (T, m): each must put its frame above ``above_base``), of the forearm's top in
    wrist_1 (forearm_top (m,), plus ``top_margin``) and of the wrist frames' bottoms (wrist_z
    (8,), wrist_table (8,): a row of wrist_tables, or -1 for a fixed bottom).

    Certificates, for a (link, obstacle) pair whose spheres come within reach of the box:
    free when all its vertices lie more than ``gap`` beyond one face plane of the box (the
    hull does too), or the box lies more than ``gap`` beyond one of the link's support
    planes (separating axes: the box's faces, and the link's directions), or, when neither
    does and no collision is certified, GJK's separating axis (:func:`_gjk`) puts the hull
    more than ``hull_gap`` from the box; colliding, for a mesh link (mesh_link (L,)) and a box or
    cylinder, when GJK finds the hull closer than ``contact_gap`` to the shape shrunk by
    ``core`` (PyBullet's core of it). A self pair is free when its spheres or its plane
    separate it, or one link's directions separate the two hulls by more than ``top_margin``
    or GJK's axis by more than ``hull_self_gap``; colliding when a point of one hull lies deeper than ``depth`` inside the
    other (tested before GJK's axis), or, for the forearm against wrist_2 or wrist_3 (the
    pairs with a plane whose wrist frame is below ``contact_frames``: the ones measured), GJK
    finds points of the two hulls closer than ``self_contact_gap``. colliding when one vertex lies deeper than ``depth`` inside the obstacle
    itself (box or cylinder), or a corner of a box deeper than ``depth`` inside the link's
    hull (the link's points are its vertices and the centres of its largest faces). A link near the ground
    gets robot.py's test (its lowest vertex) within ``ground_tolerance``. Anything left (a
    pair neither test decides, a self pair its sphere and plane do not separate, a table frame
    low over the base) is UNDECIDED; a certified collision anywhere decides COLLIDING.

    bound_centre (8, 3), bound_r2 (8,): a ball around each carrier frame's obstacle spheres
    (:func:`_frame_bounds`), which only skips the spheres' own tests where they would fail.

    rec: None (numba then compiles the function without the record's code), or
    (:func:`record_size`,) int64 zeros in which an UNDECIDED verdict leaves what is left for
    PyBullet (:func:`record_size` gives the layout); the verdict is the same either way.
    """
    F = np.empty((25, 4))
    chain(q, F)  # the arm's frames in S
    # Scratch for the helpers, allocated once a call: R (a relative pose), B (a box in a
    # carrier frame), P (a link's points carried into another link's frame), S (GJK's simplex).
    R = np.empty((3, 4))
    B = np.empty((4, 3))
    n_links = link_frame.shape[0]
    most = 0
    for l in range(n_links):
        most = max(most, vstart[l + 1] - vstart[l])
    P = np.empty((most, 3))
    S = np.empty((4, 3))
    nb = obs_h.shape[0] // 3  # obstacles and the ground
    verdict = _over_base(q, F, table_frames, tables, above_base, link_frame, vstart, verts, ground_tolerance, nb, rec)
    if verdict == COLLIDING:
        return COLLIDING
    undecided = verdict == UNDECIDED
    n = centre.shape[0]
    W = np.empty((n, 3))  # the spheres in S
    for s in range(n):
        r = 3 * frame[s]
        cx, cy, cz = centre[s, 0], centre[s, 1], centre[s, 2]
        for i in range(3):
            W[s, i] = F[r + i, 0] * cx + F[r + i, 1] * cy + F[r + i, 2] * cz + F[r + i, 3]
    M = np.empty((nb, 3, 4))
    _boxes(q[0], obs_h, M)
    near = _near(F, M, W, n_links, obs, obs_link, obs_ground, obs_r2, obs_half, frame, bound_centre, bound_r2)
    # The (link, box) pairs whose spheres come near; the ground is the last box.
    for l in range(n_links):
        r0 = 3 * link_frame[l]
        for b in range(nb):
            if not near[l, b]:
                continue
            if b == nb - 1:  # the ground: robot.py's test, the lowest vertex's height
                low = _lowest(F, r0, vstart[l], vstart[l + 1], verts)
                if low < -ground_tolerance:
                    return COLLIDING
                if low <= ground_tolerance:
                    undecided = True
                    if rec is not None:
                        rec[l * nb + b] = 1
                continue
            hx, hy, hz = obs_half[3 * b], obs_half[3 * b + 1], obs_half[3 * b + 2]
            # The link's support planes first: no vertex loop. A box beyond one of them
            # holds no vertex (support[d] is the largest vertex coordinate along dirs[d], the
            # box starts more than gap further), so none deeper than depth inside it: the
            # vertex loop could neither certify a collision nor separate the pair.
            if _box_beyond_support(F, r0, M, b, hx, hy, hz, dstart[l], dstart[l + 1], dirs, support, gap, B):
                continue
            kind = kinds[b]
            v = _vertices_in_box(F, r0, M, b, kind, hx, hy, hz, vstart[l], vstart[l + 1], verts, gap, depth, P)
            if v == COLLIDING:
                return COLLIDING
            if v == FREE:
                continue
            if kind == 0 and _corner_inside(F, r0, M, b, hx, hy, hz, fstart[l], fstart[l + 1], facets, depth):
                return COLLIDING
            # The exact distance's lower bound (GJK's best separating axis) to the box (a
            # cylinder's and a prism's bounding box: farther from the link than the shape)
            # certifies the pair free beyond hull_gap (see broad_phase.HULL_GAP).
            n_points = vstart[l + 1] - vstart[l]
            if _gjk(P[:n_points], P, 0, hx, hy, hz, hull_gap, hull_gap, 0.0, S)[0] > hull_gap:
                continue
            # PyBullet's box or cylinder is its core (the shape shrunk by core) grown by
            # core: a mesh link (margin 1 mm) closer than contact_gap to the core touches it
            # (see broad_phase.CERTAIN_CONTACT; not a prism, of which only the box is known).
            if kind <= 1 and mesh_link[l] and _gjk(P[:n_points], P, kind, hx - core, hy - core, hz - core,
                                                  contact_gap, contact_gap, 0.0, S)[1] <= contact_gap:
                return COLLIDING
            undecided = True
            if rec is not None:
                rec[l * nb + b] = 1
    # The self pairs of spheres, then of links (each pair of links tested once).
    hulls = np.zeros((n_links, n_links), dtype=np.int8)  # self pairs of links: 1 apart, 2 not shown
    m = tables.shape[1]
    top = forearm_top[_cell(HALF_PI + q[3], m)] + top_margin if forearm_top.shape[0] else 0.0
    c6 = _cell(q[5], m)
    for p in range(self_a.shape[0]):
        a, b = self_a[p], self_b[p]
        dx, dy, dz = W[a, 0] - W[b, 0], W[a, 1] - W[b, 1], W[a, 2] - W[b, 2]
        if dx * dx + dy * dy + dz * dz <= self_r2[p]:
            f = pair_plane[p]
            if f >= 0:
                t = wrist_table[f]
                bottom = wrist_z[f] if t < 0 else wrist_z[f] - wrist_tables[t, c6]
                if bottom > top:
                    continue
            la, lb = sphere_link[a], sphere_link[b]
            if hulls[la, lb] == 0:
                # the pairs measured for a contact: pair_plane 5 or 6, below contact_frames, the gripper's frame
                arm = 0 <= pair_plane[p] < contact_frames
                verdict = _hull_pair(F, la, lb, arm, link_frame, vstart, verts, dstart, dirs, support, fstart, facets,
                                     top_margin, depth, hull_self_gap, self_contact_gap, R, P, S)
                if verdict == COLLIDING:
                    return COLLIDING
                hulls[la, lb] = 1 if verdict == FREE else 2
            if hulls[la, lb] == 2:
                undecided = True  # keep looking: a collision certified further on still decides
                if rec is not None:
                    rec[n_links * nb + la * n_links + lb] = 1
    return UNDECIDED if undecided else FREE


def record_size(n_links: int, n_obstacles: int) -> int:
    """The length of :func:`_classify`'s record: (link l, box b) at l (O + 1) + b, the ground
    being box O (a link whose lowest vertex is within the ground tolerance); then the self
    pairs of links (a, b) at L (O + 1) + a L + b; last, 8 flags: carrier frame f's plane over
    the base did not separate it."""
    return n_links * (n_obstacles + 1) + n_links * n_links + 8


# The robot's arrays, packed: a numba call unboxes each argument (about 75 ns each: 2.6 us for
# the 36 that _classify took before packing, a third of a free configuration's cost), so the arrays that are fixed
# for a robot travel in two buffers, one of floats and one of integers whose head holds each
# array's (offset, rows, columns). Unpacked, they are views of the same values: same verdicts.
FLOATS = ("centre", "obs_r2", "verts", "dirs", "support", "facets", "self_r2", "tables", "forearm_top",
          "wrist_z", "wrist_tables", "scalars", "bound_centre", "bound_r2")
INTS = ("frame", "obs", "obs_link", "obs_ground", "link_frame", "vstart", "dstart", "sphere_link", "fstart",
        "self_a", "self_b", "pair_plane", "table_frames", "wrist_table", "mesh_link")
SCALARS = ("above_base", "top_margin", "gap", "depth", "ground_tolerance", "self_contact_gap", "contact_frames", "contact_gap", "core",
           "hull_gap", "hull_self_gap")
# Each array's row in the packed index (the integer arrays' rows follow the float arrays'),
# and each number's place among the scalars; numba reads these module ints as constants.
# Each is named "_" + its name in upper case; _check_rows below holds them to the name lists.
(_CENTRE, _OBS_R2, _VERTS, _DIRS, _SUPPORT, _FACETS, _SELF_R2, _TABLES, _FOREARM_TOP, _WRIST_Z, _WRIST_TABLES,
 _SCALARS, _BOUND_CENTRE, _BOUND_R2) = range(len(FLOATS))
(_FRAME, _OBS, _OBS_LINK, _OBS_GROUND, _LINK_FRAME, _VSTART, _DSTART, _SPHERE_LINK, _FSTART, _SELF_A, _SELF_B,
 _PAIR_PLANE, _TABLE_FRAMES, _WRIST_TABLE, _MESH_LINK) = range(len(FLOATS), len(FLOATS) + len(INTS))
(_ABOVE_BASE, _TOP_MARGIN, _GAP, _DEPTH, _GROUND_TOLERANCE, _SELF_CONTACT_GAP, _CONTACT_FRAMES, _CONTACT_GAP, _CORE,
 _HULL_GAP, _HULL_SELF_GAP) = range(len(SCALARS))


def _check_rows() -> None:
    """At import: every name of the lists has its constant, at its place (a list reordered,
    grown or shrunk without its constants would unpack the wrong arrays)."""
    here = globals()
    for names, base in ((FLOATS, 0), (INTS, len(FLOATS)), (SCALARS, 0)):
        for i, name in enumerate(names):
            if here.get("_" + name.upper()) != base + i:
                raise ImportError(f"sphere_kernel: _{name.upper()} is not {base + i}, the place of {name!r} in its list")


_check_rows()


def pack(**arrays) -> tuple[np.ndarray, np.ndarray]:
    """(floats, ints): the arrays named in :data:`FLOATS` and :data:`INTS` and the numbers
    named in :data:`SCALARS`, packed for :func:`classify` (1-D arrays count one column)."""
    arrays = dict(arrays, scalars=np.array([float(arrays.pop(n)) for n in SCALARS]))
    arrays["bound_centre"], arrays["bound_r2"] = _frame_bounds(arrays["centre"], arrays["frame"], arrays["obs"], arrays["obs_r2"])
    head = 3 * (len(FLOATS) + len(INTS))
    floats, ints, index = [], [], []
    for names, parts, dtype, start in ((FLOATS, floats, np.float64, 0), (INTS, ints, np.int64, head)):
        offset = start
        for name in names:
            a = np.asarray(arrays[name]).astype(dtype)
            a = a if a.ndim == 2 else a.reshape(-1, 1)
            index += [offset, a.shape[0], a.shape[1]]
            parts.append(a.ravel())
            offset += a.size
    return np.concatenate(floats), np.concatenate([np.array(index, dtype=np.int64), *ints])


def _frame_bounds(centre, frame, obs, obs_r2, frames: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """For each carrier frame, a ball (centre in the frame, squared radius) holding its
    obstacle spheres, radius 1 um larger; squared radius -1 for a frame with none (its ball
    is never near)."""
    obs = np.asarray(obs)
    carrier, radius = np.asarray(frame)[obs], np.sqrt(np.asarray(obs_r2))
    c, r2 = np.zeros((frames, 3)), np.full(frames, -1.0)
    for f in range(frames):
        mine = carrier == f
        if mine.any():
            p = np.asarray(centre)[obs[mine]]
            c[f] = 0.5 * (p.min(axis=0) + p.max(axis=0))
            r2[f] = (float((np.linalg.norm(p - c[f], axis=1) + radius[mine]).max()) + 1e-6) ** 2
    return c, r2


@njit(cache=True, nogil=True)
def _rows(buf, ints, i):
    """Packed array i (its row i of the index) of buf, 1-D."""
    o, n = ints[3 * i], ints[3 * i + 1]
    return buf[o:o + n]


@njit(cache=True, nogil=True)
def _table(buf, ints, i):
    """Packed array i of buf, 2-D."""
    o, n, c = ints[3 * i], ints[3 * i + 1], ints[3 * i + 2]
    return buf[o:o + n * c].reshape((n, c))


@njit(cache=True, nogil=True)
def classify(q, floats, ints, obs_h, obs_half, kinds):
    """:func:`_classify` for q (6,), the robot packed by :func:`pack` and the obstacles."""
    return classify_recorded(q, floats, ints, obs_h, obs_half, kinds, None)  # None: compiled without the record's code


@njit(cache=True, nogil=True)
def classify_recorded(q, floats, ints, obs_h, obs_half, kinds, rec):
    """:func:`classify`, with the record ``rec`` (int64 zeros of :func:`record_size`) of what
    an UNDECIDED verdict leaves to PyBullet."""
    s = _rows(floats, ints, _SCALARS)
    return _classify(q, _table(floats, ints, _CENTRE), _rows(ints, ints, _FRAME),
                     _rows(ints, ints, _OBS), _rows(ints, ints, _OBS_LINK), _rows(ints, ints, _OBS_GROUND),
                     _rows(floats, ints, _OBS_R2), obs_h, obs_half, kinds, _rows(ints, ints, _LINK_FRAME),
                     _rows(ints, ints, _VSTART), _table(floats, ints, _VERTS), _rows(ints, ints, _DSTART),
                     _table(floats, ints, _DIRS), _rows(floats, ints, _SUPPORT), _rows(ints, ints, _SPHERE_LINK),
                     _rows(ints, ints, _FSTART), _table(floats, ints, _FACETS), _rows(ints, ints, _SELF_A),
                     _rows(ints, ints, _SELF_B), _rows(floats, ints, _SELF_R2), _rows(ints, ints, _PAIR_PLANE),
                     _rows(ints, ints, _TABLE_FRAMES), _table(floats, ints, _TABLES), s[_ABOVE_BASE],
                     _rows(floats, ints, _FOREARM_TOP), _rows(floats, ints, _WRIST_Z), _rows(ints, ints, _WRIST_TABLE),
                     _table(floats, ints, _WRIST_TABLES), s[_TOP_MARGIN], s[_GAP], s[_DEPTH], s[_GROUND_TOLERANCE],
                     s[_SELF_CONTACT_GAP], int(s[_CONTACT_FRAMES]), _rows(ints, ints, _MESH_LINK), s[_CONTACT_GAP],
                     s[_CORE], s[_HULL_GAP], s[_HULL_SELF_GAP], _table(floats, ints, _BOUND_CENTRE),
                     _rows(floats, ints, _BOUND_R2), rec)


@njit(cache=True, nogil=True)
def classify_within_recorded(q, limits, floats, ints, obs_h, obs_half, kinds, rec):
    """:func:`classify_recorded` for q (6,) inside the joint limits [-limits, limits], else
    COLLIDING (invalid): the planning scene's whole usual case in one compiled call, which
    also records what an UNDECIDED verdict leaves to PyBullet."""
    for j in range(6):
        if q[j] < -limits[j] or q[j] > limits[j]:
            return COLLIDING
    return classify_recorded(q, floats, ints, obs_h, obs_half, kinds, rec)


@njit(cache=True, nogil=True)
def classify_run_recorded(qs, start, stop, limits, floats, ints, obs_h, obs_half, kinds, rec):
    """:func:`classify_recorded` for the rows qs[start:stop] in order, up to the first one not FREE.

    Returns (index, verdict): the first row not certified free and its verdict (a row
    outside the joint limits [-limits, limits] is COLLIDING, i.e. invalid), or (stop, FREE).
    One call for a whole edge: the per-call overhead is paid once. ``rec`` records what the
    row it stops at left, if UNDECIDED (a FREE row records nothing: only a pair no
    certificate decided is recorded, and then the verdict is not FREE)."""
    for i in range(start, stop):
        q = qs[i]
        for j in range(6):
            if q[j] < -limits[j] or q[j] > limits[j]:
                return i, COLLIDING
        v = classify_recorded(q, floats, ints, obs_h, obs_half, kinds, rec)
        if v != FREE:
            return i, v
    return stop, FREE
