"""A 2D pose graph optimized with scipy's sparse trust-region least squares and a robust loss.

Nodes are planar poses ``(x, y, theta)`` in W; an edge ``i -> j`` measures the pose of ``j``
in the frame of ``i``, ``z = (R_i^T (t_j - t_i), theta_j - theta_i)``, with an information
matrix. The first node (or any node marked fixed) anchors the gauge. A heading prior on a
node measures its absolute ``theta`` (a compass), ``e = wrap(theta_k - psi) / sigma``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix, csr_matrix

from nav.slam.matcher import wrap_angle


def relative_pose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pose of ``b`` in the frame of ``a`` (both (3,) or (N, 3) x, y, theta in W)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[..., 2] - a[..., 2])], -1)


def compose(a: np.ndarray, rel: np.ndarray) -> np.ndarray:
    """``a (+) rel``: the pose (3,) or (N, 3) whose pose in the frame of ``a`` is ``rel``."""
    a = np.asarray(a, dtype=float)
    rel = np.asarray(rel, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack(
        [
            a[..., 0] + c * rel[..., 0] - s * rel[..., 1],
            a[..., 1] + s * rel[..., 0] + c * rel[..., 1],
            wrap_angle(a[..., 2] + rel[..., 2]),
        ],
        -1,
    )


@dataclass(frozen=True)
class Edge:
    """One relative-pose constraint."""

    i: int  # from-node
    j: int  # to-node
    z: np.ndarray  # (3,) pose of j in i's frame [m, m, rad]
    sqrt_info: np.ndarray  # (3, 3) upper Cholesky factor U of the information, U^T U = Omega


class PoseGraph:
    """Nodes, edges and a sparse robust optimizer.

    Parameters
    ----------
    loss
        scipy ``least_squares`` loss on the whitened residuals ('soft_l1', 'huber', 'cauchy',
        'linear').
    f_scale
        Soft inlier threshold of the loss in whitened units [-].
    """

    def __init__(self, loss: str = "soft_l1", f_scale: float = 2.0) -> None:
        self.poses: list[np.ndarray] = []
        self.edges: list[Edge] = []
        self.fixed: set[int] = set()
        self.headings: list[tuple[int, float, float]] = []  # (node, psi [rad], sigma [rad])
        self.loss = loss
        self.f_scale = f_scale

    def add_node(self, pose: np.ndarray, fixed: bool = False) -> int:
        """Add a node at (3,) ``pose`` (x [m], y [m], theta [rad]); returns its index."""
        self.poses.append(np.asarray(pose, dtype=float).reshape(3).copy())
        k = len(self.poses) - 1
        if fixed or k == 0:
            self.fixed.add(k)
        return k

    def add_edge(
        self,
        i: int,
        j: int,
        z: np.ndarray,
        information: np.ndarray | None = None,
        sigma: tuple[float, float, float] | None = None,  # [m, m, rad] alternative to Omega
    ) -> None:
        """Constrain node ``j``'s pose in node ``i``'s frame to ``z`` (3,).

        Give the (3, 3) information matrix or the per-axis standard deviations ``sigma``.
        """
        if information is None:
            sig = np.asarray(sigma if sigma is not None else (0.05, 0.05, 0.02), dtype=float)
            information = np.diag(1.0 / sig**2)
        info = 0.5 * (np.asarray(information, float) + np.asarray(information, float).T)
        u = np.linalg.cholesky(info + 1e-12 * np.eye(3)).T
        self.edges.append(Edge(i, j, np.asarray(z, dtype=float).reshape(3), u))

    def add_heading(self, k: int, psi: float, sigma: float) -> None:
        """Constrain node ``k``'s absolute heading to ``psi`` [rad] with std ``sigma`` [rad]."""
        self.headings.append((int(k), float(psi), float(sigma)))

    def _arrays(self) -> tuple[np.ndarray, ...]:
        ii = np.array([e.i for e in self.edges], dtype=np.intp)
        jj = np.array([e.j for e in self.edges], dtype=np.intp)
        zz = np.array([e.z for e in self.edges]).reshape(-1, 3)
        uu = np.array([e.sqrt_info for e in self.edges]).reshape(-1, 3, 3)
        return ii, jj, zz, uu

    def problem(self):
        """``(fun, jac)`` of the whitened residuals over the free nodes' stacked poses.

        ``fun(v) -> (3 m + h,)`` and ``jac(v) -> (3 m + h, 3 n_free)`` CSR (``h`` heading
        priors after the ``m`` edges), with ``v`` the (3 n_free,)
        poses of the non-fixed nodes in index order (fixed nodes stay at their poses).
        """
        n = len(self.poses)
        x0 = np.array(self.poses)
        free = np.array([k not in self.fixed for k in range(n)])
        var_of = -np.ones(n, dtype=np.intp)
        var_of[free] = np.arange(free.sum())
        ii, jj, zz, uu = self._arrays()
        m = len(self.edges)
        hk = np.array([h[0] for h in self.headings], dtype=np.intp)
        hpsi = np.array([h[1] for h in self.headings], dtype=float)
        hw = 1.0 / np.array([h[2] for h in self.headings], dtype=float)
        hfree = var_of[hk] >= 0

        def full(v: np.ndarray) -> np.ndarray:
            x = x0.copy()
            x[free] = v.reshape(-1, 3)
            return x

        def fun(v: np.ndarray) -> np.ndarray:
            x = full(v)
            h = relative_pose(x[ii], x[jj])
            e = h - zz
            e[:, 2] = wrap_angle(e[:, 2])
            heading = hw * wrap_angle(x[hk, 2] - hpsi)
            return np.concatenate([np.einsum("kab,kb->ka", uu, e).ravel(), heading])

        rows_base = np.arange(m)[:, None] * 3 + np.arange(3)[None, :]  # (m, 3)

        def jac(v: np.ndarray) -> csr_matrix:
            x = full(v)
            c, s = np.cos(x[ii, 2]), np.sin(x[ii, 2])
            dt = x[jj, :2] - x[ii, :2]
            ji = np.zeros((m, 3, 3))
            jj_ = np.zeros((m, 3, 3))
            ji[:, 0, 0], ji[:, 0, 1] = -c, -s
            ji[:, 1, 0], ji[:, 1, 1] = s, -c
            ji[:, 0, 2] = -s * dt[:, 0] + c * dt[:, 1]
            ji[:, 1, 2] = -c * dt[:, 0] - s * dt[:, 1]
            ji[:, 2, 2] = -1.0
            jj_[:, 0, 0], jj_[:, 0, 1] = c, s
            jj_[:, 1, 0], jj_[:, 1, 1] = -s, c
            jj_[:, 2, 2] = 1.0
            ji = np.einsum("kab,kbc->kac", uu, ji)
            jj_ = np.einsum("kab,kbc->kac", uu, jj_)
            rows, cols, vals = [], [], []
            for node, blk in ((ii, ji), (jj, jj_)):
                vi = var_of[node]
                ok = vi >= 0
                r = np.repeat(rows_base[ok][:, :, None], 3, axis=2)
                cc = np.repeat((vi[ok][:, None] * 3 + np.arange(3))[:, None, :], 3, axis=1)
                rows.append(r.ravel())
                cols.append(cc.ravel())
                vals.append(blk[ok].ravel())
            # heading priors: d e / d theta_k = 1 / sigma, one row each after the edges'
            rows.append(3 * m + np.nonzero(hfree)[0])
            cols.append(var_of[hk[hfree]] * 3 + 2)
            vals.append(hw[hfree])
            return coo_matrix(
                (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                shape=(3 * m + len(hk), 3 * int(free.sum())),
            ).tocsr()

        return fun, jac

    def optimize(self, max_nfev: int = 50) -> np.ndarray:
        """Optimize all free nodes; updates and returns the (N, 3) poses.

        Residual of edge k: ``e_k = U_k (h(x_i, x_j) - z_k)`` with the angle wrapped, where
        ``h = (R_i^T (t_j - t_i), theta_j - theta_i)``. Jacobian blocks (before U_k):

            dh_t/dt_i = -R_i^T,  dh_t/dt_j = R_i^T,
            dh_t/dtheta_i = dR_i^T/dtheta (t_j - t_i) = [[-s, c], [-c, -s]] (t_j - t_i),
            dh_theta/dtheta_i = -1,  dh_theta/dtheta_j = 1.

        All whitened residuals go through scipy's robust ``loss`` with ``f_scale`` in whitened
        units: sequential edges that fit (|e| < f_scale) stay in the quadratic zone, a wrong
        loop closure (|e| >> f_scale) is down-weighted to linear ('soft_l1', 'huber') or
        logarithmic ('cauchy') growth. The Jacobian is analytic and sparse (CSR, lsmr solver).
        """
        n = len(self.poses)
        if not (self.edges or self.headings) or n < 2:
            return np.array(self.poses).reshape(-1, 3)
        free = np.array([k not in self.fixed for k in range(n)])
        if not free.any():
            return np.array(self.poses)
        x0 = np.array(self.poses)
        fun, jac = self.problem()
        sol = least_squares(
            fun,
            x0[free].ravel(),
            jac=jac,
            method="trf",
            loss=self.loss,
            f_scale=self.f_scale,
            tr_solver="lsmr",
            x_scale="jac",
            max_nfev=max_nfev,
            xtol=1e-8,
            # a relative cost change of 1e-6 per step: on the office's graphs (1000-1300
            # nodes) 3-4 evaluations instead of 4-6, the poses within 0.04 mm of 1e-8's
            ftol=1e-6,
        )
        x = x0.copy()
        x[free] = sol.x.reshape(-1, 3)
        x[:, 2] = wrap_angle(x[:, 2])
        self.poses = [p for p in x]
        return x
