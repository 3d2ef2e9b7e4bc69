"""Convex MPC on single-rigid-body dynamics: the QP (Di Carlo et al., "Dynamic Locomotion in the MIT
Cheetah 3 Through Convex Model-Predictive Control", 2018).

State ``x (13,)`` in the world frame: roll, pitch, yaw [rad]; CoM position [m]; angular velocity
[rad/s]; CoM velocity [m/s]; and a constant 1 that carries gravity. Input ``u (12,)``: ground
reaction force on each foot (FL, FR, RL, RR) × (x, y, z) [N], world frame.

Continuous dynamics, linearized about the reference yaw ψ_k of each horizon step (small roll/pitch):

    d(rpy)/dt = Rz(ψ_k)ᵀ ω,  dp/dt = v,
    dω/dt = I_w⁻¹ Σ r_i × f_i  (I_w = Rz(ψ_k) I_b Rz(ψ_k)ᵀ, r_i foot − CoM),  dv/dt = Σ f_i / m + g,

discretized by forward Euler at ``MPCConfig.dt``. The QP is *condensed*: the states are eliminated,
``X = Sx x0 + Su U``, and the decision variables are the forces only:

    min_U  ½ Uᵀ H U + gᵀ U,   H = Suᵀ Q Su + α I,   g = Suᵀ Q (Sx x0 − X_ref)
    s.t.   A f ≤ 0 per stance foot and step (friction pyramid, :func:`friction_rows`),
           fz_min ≤ f_z ≤ fz_max

The CasADi function of :func:`build_qp_function` is the definition of (H, g). :func:`condense_blocks`
computes the same matrices for B envs at once in numpy from the structure of the dynamics (the
default builder, ``MPCConfig.qp_builder = "condensed"``); the tests hold the two equal.
:class:`.solver.BatchedConvexMPC` keeps only the stance forces as variables and solves the QPs.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from smoothturn.geometry import skew

GRAVITY = 9.81
NX, NU = 13, 12
FRICTION_CONES = ("box", "diamond")
QP_BUILDERS = ("condensed", "casadi")


def friction_rows(mu: float, cone: str = "box") -> np.ndarray:
    """``(4, 3)`` rows ``A`` with ``A f ≤ 0`` ⇔ ``f`` in the friction pyramid (``MPCConfig.friction_cone``)."""
    if cone == "box":
        return np.array([[1, 0, -mu], [-1, 0, -mu], [0, 1, -mu], [0, -1, -mu]], dtype=float)
    if cone == "diamond":
        return np.array([[1, 1, -mu], [1, -1, -mu], [-1, 1, -mu], [-1, -1, -mu]], dtype=float)
    raise ValueError(f"friction cone must be one of {FRICTION_CONES}, got {cone!r}")


def friction_pyramid(mu: float, horizon: int, cone: str = "box") -> np.ndarray:
    """``(16 N, 12 N)`` matrix C with ``C U ≤ 0`` ⇔ every foot's force of every step in the pyramid
    (:func:`friction_rows`: ``|f_x|, |f_y| ≤ μ f_z`` for ``"box"``, ``|f_x| + |f_y| ≤ μ f_z`` for ``"diamond"``)."""
    return np.kron(np.eye(4 * horizon), friction_rows(mu, cone))


def project_to_cone(f: np.ndarray, mu: float | np.ndarray, cone: str = "box") -> np.ndarray:
    """Forces ``(..., 3)`` with the tangential part shrunk into the friction pyramid (``f_z`` kept); ``mu`` a
    scalar or an array that broadcasts against ``f[..., :1]``."""
    f = np.array(f, dtype=float)
    fz = np.maximum(f[..., 2:3], 0.0)
    if cone == "box":
        f[..., :2] = np.clip(f[..., :2], -mu * fz, mu * fz)
    else:
        l1 = np.abs(f[..., :2]).sum(-1, keepdims=True)
        f[..., :2] *= np.minimum(1.0, mu * fz / np.maximum(l1, 1e-12))
    return f


@dataclass(frozen=True)
class MPCConfig:
    """Convex MPC settings (defaults: horizon 12 × 0.025 s = 0.3 s, one or more trot periods)."""

    horizon: int = 12  #: number of steps N
    dt: float = 0.025  #: step [s]
    #: friction coefficient of the pyramid. The eval floors have μ 0.6–1.0; with the diamond (below)
    #: 0.55 is within the floor's cone in every direction (the box with 0.4 is not, diagonally)
    mu: float = 0.55
    #: shape of the friction pyramid in world axes: ``"box"`` (|f_x|, |f_y| ≤ μ f_z) or ``"diamond"``
    #: (|f_x| + |f_y| ≤ μ f_z). MuJoCo's pyramidal cone (condim 3) is the diamond: its edges are
    #: n ± μ t₁, n ± μ t₂, and on the flat floor the contact frame's tangents are the world x and y
    #: axes. The box allows √2 μ f_z diagonally, past the floor's cone for μ_floor < √2 μ.
    friction_cone: str = "diamond"
    fz_min: float = 0.0  #: minimum normal force on a stance foot [N]
    fz_max: float = 180.0  #: maximum normal force [N]
    #: state weights for (roll, pitch, yaw, x, y, z, ωx, ωy, ωz, vx, vy, vz). The height weight is
    #: high because at 5 m/s² the diamond cone needs f_z ≥ m a / μ ≈ 0.93 m g: tracking the
    #: acceleration pushes the base up; with a weight of 200 it rises to ~0.40 m (legs near straight)
    #: on hard grid episodes, which then fall without the cross-track feedback (``bench_mpc.py --falls``).
    q_weights: tuple = (50.0, 50.0, 30.0, 40.0, 40.0, 500.0, 1.0, 1.0, 1.0, 20.0, 20.0, 1.0)
    alpha: float = 1e-5  #: force regularization
    #: proxsuite absolute tolerance (primal residual in N): with H's eigenvalues spanning 1e-5…5,
    #: much tighter tolerances make proxsuite stall and report PRIMAL_INFEASIBLE
    eps_abs: float = 1e-3
    #: proxsuite's infeasibility-detection tolerance (``"batchqp"`` backend); tight, so that a slow but
    #: feasible solve is not declared infeasible (the QP is always feasible: f = 0)
    eps_primal_inf: float = 1e-9
    max_iter: int = 200  #: proxsuite iteration budget per solve
    #: how each env's (H, g) is built: ``"condensed"`` (:func:`condense_blocks`, all envs in one numpy
    #: call) or ``"casadi"`` (:func:`build_qp_function`, the definition, one call per env; slower)
    qp_builder: str = "condensed"

    def __post_init__(self):
        if self.friction_cone not in FRICTION_CONES:
            raise ValueError(f"MPCConfig.friction_cone must be one of {FRICTION_CONES}, got {self.friction_cone!r}")
        if self.qp_builder not in QP_BUILDERS:
            raise ValueError(f"MPCConfig.qp_builder must be one of {QP_BUILDERS}, got {self.qp_builder!r}")
        # a list (JSON, TOML) becomes a tuple: the config keys cached matrices, so it must hash
        q = tuple(float(w) for w in self.q_weights)
        if len(q) != 12:
            raise ValueError(f"MPCConfig.q_weights needs 12 weights (rpy, xyz, ω, v), got {len(q)}")
        object.__setattr__(self, "q_weights", q)


def build_qp_function(mass: float, inertia_b: np.ndarray, cfg: MPCConfig) -> ca.Function:
    """CasADi function ``(x0 (13,), xref (13, N), r (12, N), yaw (N,), q (13,), alpha, d (6,)) -> (H, g)``.

    ``r[:, k]`` are the four foot positions relative to the CoM (world frame) at step k; ``yaw[k]``
    the yaw used to linearize step k; ``d`` a constant disturbance acceleration, angular [rad/s²] and
    linear [m/s²] (world), added to the dynamics of ω and v (:class:`.robust.DisturbanceObserver`).
    """
    N, dt = cfg.horizon, cfg.dt
    x0 = ca.MX.sym("x0", NX)
    xref = ca.MX.sym("xref", NX, N)
    r = ca.MX.sym("r", 12, N)
    yaw = ca.MX.sym("yaw", N)
    qw = ca.MX.sym("q", NX)
    alpha = ca.MX.sym("alpha")
    d = ca.MX.sym("d", 6)
    I_inv = np.linalg.inv(inertia_b)
    rows, xs = [], []
    prev, xk = None, x0
    for k in range(N):
        c, s = ca.cos(yaw[k]), ca.sin(yaw[k])
        Rz = ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))
        A = ca.MX.eye(NX)
        A[0:3, 6:9] = Rz.T * dt
        A[3:6, 9:12] = ca.MX.eye(3) * dt
        A[11, 12] = -GRAVITY * dt
        A[6:12, 12] += d * dt
        Iw_inv = Rz @ I_inv @ Rz.T
        B = ca.MX(NX, NU)
        for i in range(4):
            B[6:9, 3 * i:3 * i + 3] = Iw_inv @ ca.skew(r[3 * i:3 * i + 3, k]) * dt
            B[9:12, 3 * i:3 * i + 3] = ca.MX.eye(3) * (dt / mass)
        if prev is None:
            row = ca.horzcat(B, ca.MX(NX, NU * (N - 1)))
        else:
            row = ca.horzcat(A @ prev[:, :NU * k], B, ca.MX(NX, NU * (N - k - 1)))
        xk = A @ xk
        rows.append(row)
        xs.append(xk)
        prev = row
    Su = ca.vertcat(*rows)
    Sx = ca.vertcat(*xs)
    qb = ca.repmat(qw, N, 1)
    W = Su * ca.repmat(ca.sqrt(qb), 1, NU * N)
    H = W.T @ W + alpha * ca.MX.eye(NU * N)
    g = Su.T @ (qb * (Sx - ca.vec(xref)))
    return ca.Function("srb_condensed_qp", [x0, xref, r, yaw, qw, alpha, d], [ca.densify(H), g],
                       ["x0", "xref", "r", "yaw", "q", "alpha", "d"], ["H", "g"])


def condense_batch(mass: float, inertia_b: np.ndarray, cfg: MPCConfig, x0: np.ndarray, xref: np.ndarray,
                   r: np.ndarray, yaw: np.ndarray, q_weights: np.ndarray, alpha: float, disturbance=None):
    """The condensed ``(H (B, 12N, 12N), g (B, 12N))`` of :func:`build_qp_function` for B envs in numpy.

    Assembled from :func:`condense_blocks` (which the batched MPC uses directly, to cut each env's
    stance rows out of the blocks without building the full matrices).
    """
    Hs, Hc, g = condense_blocks(mass, inertia_b, cfg, x0, xref, r, yaw, q_weights, alpha, disturbance)
    return Hs + Hc, g


def condense_blocks(mass: float, inertia_b: np.ndarray, cfg: MPCConfig, x0: np.ndarray, xref: np.ndarray,
                    r: np.ndarray, yaw: np.ndarray, q_weights: np.ndarray, alpha: float, disturbance=None):
    """Condensed QP for B envs as ``(Hs (B, 12N, 12N), Hc (12N, 12N), g (B, 12N))``, H = Hs + Hc.

    ``Hs`` is the state-dependent part (orientation and angular-velocity terms), ``Hc`` the
    state-independent part (position/velocity terms and α I), shared by all envs.

    ``x0 (B, 13)``, ``xref (B, 13, N)``, ``r (B, 12, N)`` foot − CoM [m, world], ``yaw (B, N)``,
    ``q_weights (13,)``, ``disturbance (B, 6)`` or None (the function's ``d``). Same dynamics,
    discretization and cost as the CasADi function (the tests
    compare the two), but built from the structure of the SRB dynamics instead of the dense
    ``Suᵀ Q Su``: a force ``u_j`` acts on the state at step ``k + 1 > j`` only through

    * angular velocity ``ω``: ``Bω_j = I_w⁻¹ [r_j]× dt`` (constant for every later step),
    * orientation ``Θ``: ``(S_k − S_j) Bω_j`` with ``S_k = Σ_{m ≤ k} Rz(ψ_m)ᵀ dt``,
    * velocity ``v``: ``Bv = dt / m`` per foot, and position ``p``: ``(k − j) dt Bv``,

    so each block ``H_ij = Σ_{k ≥ max(i, j)} Su_kiᵀ Q Su_kj`` is a short sum of 3 × 3 products (suffix
    sums over k), computed for all envs and block pairs at once: O(B N² · 3³) work instead of
    O(B (13 N)(12 N)²).
    """
    N, dt = cfg.horizon, cfg.dt
    B = x0.shape[0]
    q = np.asarray(q_weights, dtype=float)
    qT, qp_, qw, qv = q[0:3], q[3:6], q[6:9], q[9:12]
    c, s = np.cos(yaw), np.sin(yaw)  # (B, N)
    Rz = np.zeros((B, N, 3, 3))
    Rz[..., 0, 0], Rz[..., 0, 1], Rz[..., 1, 0], Rz[..., 1, 1], Rz[..., 2, 2] = c, -s, s, c, 1.0
    RzT = np.swapaxes(Rz, -1, -2)
    Iw_inv = Rz @ np.linalg.inv(inertia_b) @ RzT  # (B, N, 3, 3)
    rv = np.swapaxes(r, 1, 2).reshape(B, N, 4, 3)  # (B, N, foot, xyz)
    Bw = np.moveaxis(Iw_inv[:, :, None] @ skew(rv) * dt, 2, 3).reshape(B, N, 3, NU)  # (B, N, 3, 12)
    S = np.cumsum(RzT * dt, axis=1)  # (B, N, 3, 3), S_k = Σ_{m ≤ k} Rz_mᵀ dt
    # free response x_{k+1} = A_k x_k (A as in build_qp_function)
    xs = np.empty((B, N, NX))
    xk = np.asarray(x0, dtype=float)
    for k in range(N):
        nxt = xk.copy()
        nxt[:, 0:3] += (RzT[:, k] @ xk[:, 6:9, None])[..., 0] * dt
        nxt[:, 3:6] += xk[:, 9:12] * dt
        nxt[:, 11] -= GRAVITY * dt * xk[:, 12]
        if disturbance is not None:  # the Hessian does not depend on it: the constant state carries it
            nxt[:, 6:12] += disturbance * (dt * xk[:, 12:13])
        xs[:, k] = xk = nxt
    w = q * (xs - np.swapaxes(xref, 1, 2))  # (B, N, 13) weighted state error
    kk = np.arange(N)
    m = np.maximum(kk[:, None], kk[None, :])  # (N, N) max(i, j)

    def suffix(a):  # Σ_{k ≥ m} a_k along axis 1
        return np.flip(np.cumsum(np.flip(a, 1), 1), 1)

    # ---- Hessian, orientation/angular-velocity part: Bω_iᵀ G_ij Bω_j
    QS = qT[:, None] * S  # (B, N, 3, 3) Q_Θ S_k
    SS = suffix(np.swapaxes(S, -1, -2) @ QS)  # Σ_{k≥m} S_kᵀ Q S_k
    Sq = suffix(QS)  # Σ_{k≥m} Q S_k
    n = (N - m).astype(float)[None, :, :, None, None]
    Si = S[:, :, None]  # (B, N, 1, 3, 3) over i
    Sj = S[:, None, :]  # over j
    G = (SS[:, m] - np.swapaxes(Si, -1, -2) @ Sq[:, m] - np.swapaxes(Sq[:, m], -1, -2) @ Sj
         + n * (np.swapaxes(Si, -1, -2) @ (qT[:, None] * Sj)) + n * np.diag(qw))
    T = np.ascontiguousarray(np.swapaxes(G @ Bw[:, None], 2, 3)).reshape(B, N, 3, N * NU)  # (B, i, x, (j, c))
    Hs = (np.swapaxes(Bw, -1, -2) @ T).reshape(B, N * NU, N * NU)  # rows (i, a), columns (j, c)
    # ---- position/velocity part and regularization: state independent
    Hc = _hv_block(mass, cfg, tuple(qp_), tuple(qv), float(alpha))
    # ---- gradient
    wT, wp, ww, wv = w[..., 0:3], w[..., 3:6], w[..., 6:9], w[..., 9:12]
    sw = suffix(ww + 0.0) + suffix((np.swapaxes(S, -1, -2) @ wT[..., None])[..., 0]) \
        - (np.swapaxes(S, -1, -2) @ suffix(wT)[..., None])[..., 0]  # (B, N, 3)
    gv = suffix(wv) + dt * (suffix(kk[None, :, None] * wp) - kk[None, :, None] * suffix(wp))  # (B, N, 3)
    g = (np.swapaxes(Bw, -1, -2) @ sw[..., None])[..., 0] + np.tile(gv * (dt / mass), 4)
    return Hs, Hc, g.reshape(B, N * NU)


@functools.lru_cache(maxsize=8)
def _hv_block(mass: float, cfg: MPCConfig, qp_: tuple, qv: tuple, alpha: float) -> np.ndarray:
    """``(12N, 12N)``: the position/velocity part of H, ``Σ_k Bvᵀ (Q_v + (k−i)(k−j) dt² Q_p) Bv``, + α I."""
    N, dt = cfg.horizon, cfg.dt
    out = np.zeros((N, NU, N, NU))
    for i in range(N):
        for j in range(N):
            ks = np.arange(max(i, j), N)
            M = np.diag(len(ks) * np.asarray(qv) + np.sum((ks - i) * (ks - j)) * dt * dt * np.asarray(qp_))
            out[i, :, j, :] = np.kron(np.ones((4, 4)), M) * (dt / mass) ** 2
    return out.reshape(N * NU, N * NU) + alpha * np.eye(N * NU)

