"""Convex MPC on single-rigid-body dynamics (Di Carlo et al. 2018), built with CasADi, solved by proxsuite.

State ``x (13,)`` in the world frame: roll, pitch, yaw [rad]; CoM position [m]; angular velocity
[rad/s]; CoM velocity [m/s]; and a constant 1 that carries gravity. Input ``u (12,)``: ground
reaction force on each foot (FL, FR, RL, RR) × (x, y, z) [N], world frame.

Continuous dynamics, linearized about the reference yaw ψ_k of each horizon step (small roll/pitch):

    d(rpy)/dt = Rz(ψ_k)ᵀ ω,  dp/dt = v,
    dω/dt = I_w⁻¹ Σ r_i × f_i  (I_w = Rz(ψ_k) I_b Rz(ψ_k)ᵀ, r_i foot − CoM),  dv/dt = Σ f_i / m + g,

discretized by forward Euler at ``MPCConfig.dt``. The QP is *condensed*: the states are eliminated,
``X = Sx x0 + Su U``, and the decision variables are the forces only:

    min_U  ½ Uᵀ H U + gᵀ U,   H = Suᵀ Q Su + α I,   g = Suᵀ Q (Sx x0 − X_ref)
    s.t.   |f_x|, |f_y| ≤ μ f_z   (friction pyramid, 4 rows per stance foot and step, matrix C)
           fz_min ≤ f_z ≤ fz_max, |f_x|, |f_y| ≤ μ fz_max (box bounds, l_box/u_box)

One CasADi ``Function`` maps (x0, X_ref, foot lever arms, reference yaws, weights) to the full
``12 N`` (H, g); the QP handed to proxsuite keeps only the rows/columns of the *stance* forces
(swing forces are 0 by construction). Typically 60–75 of the 120 variables remain.

Why (measured on recorded track-episode QPs): the earlier form kept all 120 variables and pinned
the swing forces with ``l_box = u_box = 0``; with ``eps_abs`` 1e-4 N and H's eigenvalues
spanning 1e-5…5 proxsuite occasionally stalled and reported ``PRIMAL_INFEASIBLE`` (9 of 484
solves; a cold retry did not help) although f = 0 is always feasible. The reduced QP with
``eps_abs`` 1e-3 N and a tighter infeasibility test (``eps_primal_inf`` 1e-9) solved all 484
(median 7 iterations) and is ~7× cheaper. Each solve builds a fresh dense QP of its size (init
≈ 0.1 ms) and warm-starts the primal with the previous solution shifted by one step.

Failure handling (:meth:`ConvexMPC.solve`): if the solver does not report ``PROXQP_SOLVED`` (or
returns non-finite forces or violates the constraints by more than 1 N), the previous solution
shifted by one step is used (after one cold-started retry), masked to the current contact schedule and clipped to the bounds;
when there is none, the static stance ``m g / n_stance`` on every stance foot. Both are counted
(``fail_count``, ``fallback_shift_count``, ``fallback_static_count``).
"""
from __future__ import annotations

import ctypes
import functools
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
import proxsuite

GRAVITY = 9.81
#: Decimals [N] the stance forces of every solved QP are rounded to (see BatchedConvexMPC.solve): 1 mN, the
#: solver's own accuracy (``MPCConfig.eps_abs``). proxsuite's dense solver returns solutions that differ by up to
#: ~7e-10 N for the same QP at another memory address (mean 4e-11 N per QP on 996 recorded 90ccw push-1.0 QPs);
#: a 1 µN grid still let ~0.009 rounding-boundary crossings per episode through (docs/eval.md), 1 mN ~1e-5.
FORCE_DECIMALS = 3
NX, NU = 13, 12


@functools.cache
def single_thread_openmp() -> bool:
    """Limit the system libgomp (proxsuite's OpenMP runtime) to one thread.

    proxsuite's wheels link ``libgomp.so.1``; its parallel regions spin-wait for their threads, and
    on a loaded machine (two cores shared with a training run) that made a 0.3 ms solve take
    30-100 ms. The MPC QP is small: one thread is the fastest. Returns whether the call succeeded.
    """
    try:
        ctypes.CDLL("libgomp.so.1").omp_set_num_threads(1)
        return True
    except (OSError, AttributeError):
        return False


FRICTION_CONES = ("box", "diamond")


def friction_rows(mu: float, cone: str = "box") -> np.ndarray:
    """``(4, 3)`` rows ``A`` with ``A f ≤ 0`` ⇔ ``f`` in the friction pyramid (``MPCConfig.friction_cone``)."""
    if cone == "box":
        return np.array([[1, 0, -mu], [-1, 0, -mu], [0, 1, -mu], [0, -1, -mu]], dtype=float)
    if cone == "diamond":
        return np.array([[1, 1, -mu], [1, -1, -mu], [-1, 1, -mu], [-1, -1, -mu]], dtype=float)
    raise ValueError(f"friction cone must be one of {FRICTION_CONES}, got {cone!r}")


def project_to_cone(f: np.ndarray, mu: float, cone: str = "box") -> np.ndarray:
    """Forces ``(..., 3)`` with the tangential part shrunk into the friction pyramid (``f_z`` kept)."""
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

    horizon: int = 12  #: number of steps N (12 × 0.025 s = 0.3 s; 10 × 0.03 s before 2026-12-18)
    dt: float = 0.025  #: step [s]
    #: friction coefficient of the pyramid. The eval floors have μ 0.6–1.0; with the diamond (below)
    #: 0.55 is within the floor's cone in every direction (the box with 0.4 was not, diagonally)
    mu: float = 0.55
    #: shape of the friction pyramid in world axes: ``"box"`` (|f_x|, |f_y| ≤ μ f_z) or ``"diamond"``
    #: (|f_x| + |f_y| ≤ μ f_z). MuJoCo's pyramidal cone (condim 3) is the diamond: its edges are
    #: n ± μ t₁, n ± μ t₂, and on the flat floor the contact frame's tangents are the world x and y
    #: axes. The box allows √2 μ f_z diagonally, past the floor's cone for μ_floor < √2 μ.
    friction_cone: str = "diamond"
    fz_min: float = 0.0  #: minimum normal force on a stance foot [N]
    fz_max: float = 180.0  #: maximum normal force [N] (150 before 2026-12-18)
    #: state weights for (roll, pitch, yaw, x, y, z, ωx, ωy, ωz, vx, vy, vz); xy 40 and v_xy 20 (were
    #: 20 and 5) track the faster references of 2026-12-18. Height 500 (was 200): at 5 m/s² the
    #: diamond cone needs f_z ≥ m a / μ ≈ 0.93 m g, so tracking the acceleration (and the position
    #: error on top of it) pushes the base up; with 200 the MPC traded height for it and the base rose
    #: to 0.40 m (legs near straight) before each of the 9 falls of the 64-episode grid at 98a9a09.
    #: With 500 it peaks at 0.34–0.37 m on those episodes and none falls (0.36–0.39 m with the
    #: controller's cross-track feedback; docs/benchmarks.md, ``bench_mpc.py --falls``).
    q_weights: tuple = (50.0, 50.0, 30.0, 40.0, 40.0, 500.0, 1.0, 1.0, 1.0, 20.0, 20.0, 1.0)
    alpha: float = 1e-5  #: force regularization
    #: proxsuite absolute tolerance (primal residual in N). 1e-4 N was far below what matters and,
    #: with H's eigenvalues spanning 1e-5…5, made proxsuite stall and report PRIMAL_INFEASIBLE.
    eps_abs: float = 1e-3
    #: proxsuite's infeasibility-detection tolerance (default 1e-4); tighter so that a slow but
    #: feasible solve is not declared infeasible (the QP is always feasible: f = 0)
    eps_primal_inf: float = 1e-9
    max_iter: int = 200
    #: proxsuite's Ruiz preconditioning of each QP (batched MPC). Off: on 320 recorded 90ccw track QPs
    #: it changed neither the iterations (5.2 mean) nor the solutions (first-step forces within
    #: 1 mN) and cost 28 % of the solve time (0.42 → 0.30 ms per QP, one thread).
    precondition: bool = False

    def __post_init__(self):
        if self.friction_cone not in FRICTION_CONES:
            raise ValueError(f"MPCConfig.friction_cone must be one of {FRICTION_CONES}, got {self.friction_cone!r}")
        # a list (JSON, TOML) becomes a tuple: the config keys cached matrices, so it must hash
        q = tuple(float(w) for w in self.q_weights)
        if len(q) != 12:
            raise ValueError(f"MPCConfig.q_weights needs 12 weights (rpy, xyz, ω, v), got {len(q)}")
        object.__setattr__(self, "q_weights", q)


def _skew(v):
    return ca.vertcat(ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0))


def build_qp_function(mass: float, inertia_b: np.ndarray, cfg: MPCConfig) -> ca.Function:
    """CasADi function ``(x0 (13,), xref (13, N), r (12, N), yaw (N,), q (13,), alpha) -> (H, g)``.

    ``r[:, k]`` are the four foot positions relative to the CoM (world frame) at step k; ``yaw[k]``
    the yaw used to linearize step k.
    """
    N, dt = cfg.horizon, cfg.dt
    x0 = ca.MX.sym("x0", NX)
    xref = ca.MX.sym("xref", NX, N)
    r = ca.MX.sym("r", 12, N)
    yaw = ca.MX.sym("yaw", N)
    qw = ca.MX.sym("q", NX)
    alpha = ca.MX.sym("alpha")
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
        Iw_inv = Rz @ I_inv @ Rz.T
        B = ca.MX(NX, NU)
        for i in range(4):
            B[6:9, 3 * i:3 * i + 3] = Iw_inv @ _skew(r[3 * i:3 * i + 3, k]) * dt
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
    return ca.Function("srb_condensed_qp", [x0, xref, r, yaw, qw, alpha], [ca.densify(H), g],
                       ["x0", "xref", "r", "yaw", "q", "alpha"], ["H", "g"])


def friction_pyramid(mu: float, horizon: int, cone: str = "box") -> np.ndarray:
    """``(16 N, 12 N)`` matrix C with ``C U ≤ 0`` ⇔ every foot's force of every step in the pyramid
    (:func:`friction_rows`: ``|f_x|, |f_y| ≤ μ f_z`` for ``"box"``, ``|f_x| + |f_y| ≤ μ f_z`` for ``"diamond"``)."""
    return np.kron(np.eye(4 * horizon), friction_rows(mu, cone))


class ConvexMPC:
    """Condensed SRB MPC: ``solve(x0, xref, r, yaw, contacts) -> forces (N, 4, 3)``."""

    def __init__(self, mass: float, inertia_b: np.ndarray, cfg: MPCConfig = MPCConfig()):
        single_thread_openmp()
        self.cfg = cfg
        self.mass = float(mass)
        self.inertia_b = np.asarray(inertia_b, dtype=float)
        self.fun = build_qp_function(self.mass, self.inertia_b, cfg)
        N = cfg.horizon
        self.n = NU * N
        self._pyramids: dict[int, np.ndarray] = {}  #: friction-pyramid matrix per number of stance feet
        self.q = np.r_[np.asarray(cfg.q_weights, dtype=float), 0.0]
        self.qp = None
        self.prev_u: np.ndarray | None = None
        self.prev_contacts: np.ndarray | None = None
        self.solve_times: list[float] = []  #: wall seconds per proxsuite solve (the QP only)
        self.solve_cpu_times: list[float] = []  #: CPU seconds of this thread per solve
        self.build_times: list[float] = []  #: wall seconds per CasADi matrix evaluation (+ reduction)
        self.build_cpu_times: list[float] = []  #: CPU seconds of this thread per matrix evaluation
        self.fail_count = 0  #: solves that ended in the fallback
        self.retry_count = 0  #: warm-started solves that failed and were retried cold
        self.fallback_shift_count = 0
        self.fallback_static_count = 0
        self.last_status = "not run"

    def reset(self) -> None:
        self.prev_u = None
        self.prev_contacts = None

    def bounds(self, contacts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Box bounds ``(12 N,)`` for a contact schedule ``(N, 4)`` (1 stance, 0 swing)."""
        c = np.asarray(contacts, dtype=float).reshape(-1, 4, 1)
        cfg = self.cfg
        hi = np.array([cfg.mu * cfg.fz_max, cfg.mu * cfg.fz_max, cfg.fz_max])
        lo = np.array([-cfg.mu * cfg.fz_max, -cfg.mu * cfg.fz_max, cfg.fz_min])
        return (c * lo).reshape(-1), (c * hi).reshape(-1)

    def matrices(self, x0, xref, r, yaw):
        H, g = self.fun(x0, xref, r, yaw, self.q, self.cfg.alpha)
        return np.asarray(H), np.asarray(g).reshape(-1)

    def solve(self, x0: np.ndarray, xref: np.ndarray, r: np.ndarray, yaw: np.ndarray,
              contacts: np.ndarray) -> tuple[np.ndarray, bool]:
        """Forces ``(N, 4, 3)`` [N, world] and whether the QP was solved (False: fallback used).

        ``x0 (13,)``, ``xref (13, N)``, ``r (12, N)`` foot − CoM [m, world], ``yaw (N,)``,
        ``contacts (N, 4)`` bool stance schedule.

        Only the stance forces are decision variables (see the module notes): the rows and columns
        of swing forces are dropped from H and g, which fixes them at 0 without degenerate
        ``l_box = u_box`` bounds and makes the QP 40–60 % smaller.
        """
        N = self.cfg.horizon
        contacts = np.asarray(contacts, dtype=bool).reshape(N, 4)
        t0, c0 = time.perf_counter(), time.thread_time()
        H, g = self.matrices(x0, xref, r, yaw)
        lb, ub = self.bounds(contacts)
        feet = np.flatnonzero(contacts.reshape(-1))
        idx = (3 * feet[:, None] + np.arange(3)).reshape(-1)
        nf = feet.size
        self.build_times.append(time.perf_counter() - t0)
        self.build_cpu_times.append(time.thread_time() - c0)
        ok, U = False, None
        try:
            if not (np.isfinite(H).all() and np.isfinite(g).all()):
                raise FloatingPointError("non-finite QP matrices")
            if nf == 0:
                raise ValueError("no stance foot in the horizon")
            Hr, gr, lbr, ubr = H[np.ix_(idx, idx)], g[idx], lb[idx], ub[idx]
            x_ws = self._shifted(contacts)
            x_ws = (self._static(contacts) if x_ws is None else x_ws).reshape(-1)[idx]
            t1 = time.perf_counter()
            c1 = time.thread_time()
            self.qp = qp = self._new_qp(nf)
            qp.init(Hr, gr, None, None, self._pyramid(nf), np.full(4 * nf, -1e20), np.zeros(4 * nf), lbr, ubr)
            qp.solve(np.clip(x_ws, lbr, ubr), None, None)
            self.solve_times.append(time.perf_counter() - t1)
            self.solve_cpu_times.append(time.thread_time() - c1)
            ok, Ur = self._check(nf, lbr, ubr)
            if not ok:  # one cold retry before the fallback
                self.retry_count += 1
                qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
                qp.solve()
                ok, Ur = self._check(nf, lbr, ubr)
            if ok:
                U = np.zeros(self.n)
                U[idx] = Ur
        except Exception as exc:  # solver failure of any kind → fallback below
            self.last_status = f"error: {exc}"
        if ok:
            forces = U.reshape(N, 4, 3)
        else:
            self.fail_count += 1
            forces = self._fallback(contacts, lb, ub)
        self.prev_u = forces.copy()
        return forces, ok

    def _new_qp(self, nf: int):
        """Dense proxsuite QP for ``nf`` stance feet over the horizon (3 nf variables, 4 nf rows + box)."""
        cfg = self.cfg
        qp = proxsuite.proxqp.dense.QP(3 * nf, 0, 4 * nf, True)
        st = qp.settings
        st.eps_abs = cfg.eps_abs
        st.eps_rel = 0.0
        st.max_iter = cfg.max_iter
        st.eps_primal_inf = cfg.eps_primal_inf
        st.eps_dual_inf = cfg.eps_primal_inf
        st.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
        return qp

    def _pyramid(self, nf: int) -> np.ndarray:
        C = self._pyramids.get(nf)
        if C is None:
            C = self._pyramids[nf] = np.kron(np.eye(nf), friction_rows(self.cfg.mu, self.cfg.friction_cone))
        return C

    def _check(self, nf, lb, ub):
        res = self.qp.results
        status = res.info.status
        self.last_status = str(status).split(".")[-1]
        U = np.array(res.x)
        ok = (status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED and np.isfinite(U).all()
              and self._violation(self._pyramid(nf), U, lb, ub) < 1.0)
        return ok, U

    @staticmethod
    def _violation(C, U, lb, ub) -> float:
        return float(max(np.max(C @ U, initial=0.0), np.max(lb - U, initial=0.0), np.max(U - ub, initial=0.0)))

    def _shifted(self, contacts):
        if self.prev_u is None:
            return None
        u = np.concatenate([self.prev_u[1:], self.prev_u[-1:]], axis=0)
        return u * contacts[:, :, None]

    def _static(self, contacts):
        n = contacts.sum(1, keepdims=True).clip(1)
        f = np.zeros((self.cfg.horizon, 4, 3))
        f[:, :, 2] = contacts * self.mass * GRAVITY / n
        return f

    def _fallback(self, contacts, lb, ub) -> np.ndarray:
        """Previous solution shifted (masked to the contacts, clipped to bounds), else static stance."""
        shifted = self._shifted(contacts)
        if shifted is not None and np.isfinite(shifted).all() and shifted[0, :, 2].sum() > 0.3 * self.mass * GRAVITY:
            self.fallback_shift_count += 1
            f = np.clip(shifted.reshape(-1), lb, ub).reshape(shifted.shape)
        else:
            self.fallback_static_count += 1
            f = np.clip(self._static(contacts).reshape(-1), lb, ub).reshape(-1, 4, 3)
        # project onto the pyramid: shrink tangential components where needed
        return project_to_cone(f, self.cfg.mu, self.cfg.friction_cone)


# --------------------------------------------------------------------------- B envs at once


def condense_batch(mass: float, inertia_b: np.ndarray, cfg: MPCConfig, x0: np.ndarray, xref: np.ndarray,
                   r: np.ndarray, yaw: np.ndarray, q_weights: np.ndarray, alpha: float):
    """The condensed ``(H (B, 12N, 12N), g (B, 12N))`` of :func:`build_qp_function` for B envs in numpy.

    Assembled from :func:`condense_blocks` (which the batched MPC uses directly, to cut each env's
    stance rows out of the blocks without building the full matrices).
    """
    Hs, Hc, g = condense_blocks(mass, inertia_b, cfg, x0, xref, r, yaw, q_weights, alpha)
    return Hs + Hc, g


def condense_blocks(mass: float, inertia_b: np.ndarray, cfg: MPCConfig, x0: np.ndarray, xref: np.ndarray,
                    r: np.ndarray, yaw: np.ndarray, q_weights: np.ndarray, alpha: float):
    """Condensed QP for B envs as ``(Hs (B, 12N, 12N), Hc (12N, 12N), g (B, 12N))``, H = Hs + Hc.

    ``Hs`` is the state-dependent part (orientation and angular-velocity terms), ``Hc`` the
    state-independent part (position/velocity terms and α I), shared by all envs.

    ``x0 (B, 13)``, ``xref (B, 13, N)``, ``r (B, 12, N)`` foot − CoM [m, world], ``yaw (B, N)``,
    ``q_weights (13,)``. Same dynamics, discretization and cost as the CasADi function (the tests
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
    z = np.zeros_like(rv[..., 0])
    skew = np.stack([np.stack([z, -rv[..., 2], rv[..., 1]], -1), np.stack([rv[..., 2], z, -rv[..., 0]], -1),
                     np.stack([-rv[..., 1], rv[..., 0], z], -1)], -2)  # (B, N, 4, 3, 3)
    Bw = np.moveaxis(Iw_inv[:, :, None] @ skew * dt, 2, 3).reshape(B, N, 3, NU)  # (B, N, 3, 12)
    S = np.cumsum(RzT * dt, axis=1)  # (B, N, 3, 3), S_k = Σ_{m ≤ k} Rz_mᵀ dt
    # free response x_{k+1} = A_k x_k (A as in build_qp_function)
    xs = np.empty((B, N, NX))
    xk = np.asarray(x0, dtype=float)
    for k in range(N):
        nxt = xk.copy()
        nxt[:, 0:3] += (RzT[:, k] @ xk[:, 6:9, None])[..., 0] * dt
        nxt[:, 3:6] += xk[:, 9:12] * dt
        nxt[:, 11] -= GRAVITY * dt * xk[:, 12]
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


class BatchedConvexMPC:
    """The condensed SRB MPC of :class:`ConvexMPC` for B envs: one numpy condensing, one parallel solve.

    Per env the QP is the same as :class:`ConvexMPC`'s (stance forces only, friction pyramid,
    ``fz_min ≤ f_z ≤ fz_max``) except that the normal-force bounds are rows of the inequality
    matrix instead of box bounds, because QPs built in place in a ``proxsuite.proxqp.dense.BatchQP``
    have no box constraints (the tangential box bounds ``|f_x|, |f_y| ≤ μ fz_max`` are implied by the
    pyramid and ``f_z ≤ fz_max``). The envs' QPs of one tick are solved in parallel by ``threads``
    threads (0: all cores), with one of two proxsuite paths (``backend``):

    * ``"threads"`` (default): ``proxsuite.proxqp.dense.solve_no_gil`` on a thread pool, each thread
      setting up and solving its share of the QPs without holding the GIL;
    * ``"batchqp"``: the QPs built in place in a ``proxsuite.proxqp.dense.BatchQP`` and solved by
      ``solve_in_parallel``; its ``init`` runs serially in the calling thread. On 320 recorded
      track QPs it took 138–186 ms against 83–102 ms for ``"threads"`` on one thread, 80–94 against
      60–64 ms on two; inside the controller (64 envs, two threads) both took ~25 ms per tick
      (``benchmarks/bench_mpc.py --batch``, docs/benchmarks.md).

    Each env's primal is warm-started with its own previous solution shifted by one step.

    Failures stay per env: an env whose QP data are non-finite, whose solve does not report
    ``PROXQP_SOLVED``, or whose result is non-finite or violates the constraints by more than 1 N
    gets one cold retry, then the fallback of :class:`ConvexMPC` (its previous solution shifted,
    else the static stance), counted in that env's ``fail_count`` / ``fallback_*_count``.
    """

    def __init__(self, mass: float, inertia_b: np.ndarray, cfg: MPCConfig = MPCConfig(), threads: int = 0,
                 backend: str = "threads"):
        if backend not in ("threads", "batchqp"):
            raise ValueError(f"unknown QP backend {backend!r}; expected 'threads' or 'batchqp'")
        self.backend = backend
        self._pool, self._pool_size = None, 0
        self.cfg = cfg
        self.mass = float(mass)
        self.inertia_b = np.asarray(inertia_b, dtype=float)
        self.threads = int(threads)
        self.q = np.r_[np.asarray(cfg.q_weights, dtype=float), 0.0]
        self.num_envs = 0
        self.resize(1)
        self.last_status: list[str] = []
        self.solve_times: list[float] = []  #: wall seconds per batched solve (all envs of a tick)
        self.build_times: list[float] = []  #: wall seconds per batched condensing

    def resize(self, num_envs: int) -> None:
        """Allocate per-env memory for ``num_envs`` envs (clears it)."""
        B = self.num_envs = int(num_envs)
        N = self.cfg.horizon
        self.prev_u = np.zeros((B, N, 4, 3))
        self.has_prev = np.zeros(B, dtype=bool)
        self.fail_count = np.zeros(B, dtype=int)
        self.retry_count = np.zeros(B, dtype=int)
        self.fallback_shift_count = np.zeros(B, dtype=int)
        self.fallback_static_count = np.zeros(B, dtype=int)

    def reset(self, env_ids=None) -> None:
        """Forget the warm starts of ``env_ids`` (default all)."""
        ids = slice(None) if env_ids is None else np.asarray(env_ids, dtype=int)
        self.has_prev[ids] = False

    def _threads(self) -> int:
        """``threads``, or all cores when 0; capped by ``$SMOOTHTURN_THREADS`` (the evaluation's
        single-threaded worker processes set it to 1)."""
        import os
        n = self.threads if self.threads > 0 else (os.cpu_count() or 1)
        cap = os.environ.get("SMOOTHTURN_THREADS", "")
        return max(1, min(n, int(cap))) if cap.isdigit() else n

    @functools.lru_cache(maxsize=64)
    def _constraints(self, nf: int):
        """``C (5 nf, 3 nf)``, lower and upper bounds: friction pyramid and normal-force rows per foot-step."""
        blk = np.vstack([friction_rows(self.cfg.mu, self.cfg.friction_cone), [0.0, 0.0, 1.0]])
        C = np.kron(np.eye(nf), blk)
        lo = np.tile([-1e20, -1e20, -1e20, -1e20, self.cfg.fz_min], nf)
        hi = np.tile([0.0, 0.0, 0.0, 0.0, self.cfg.fz_max], nf)
        return C, lo, hi

    def solve(self, x0: np.ndarray, xref: np.ndarray, r: np.ndarray, yaw: np.ndarray, contacts: np.ndarray,
              envs=None) -> tuple[np.ndarray, np.ndarray]:
        """Forces ``(E, N, 4, 3)`` [N, world] and ``ok (E,)`` for the envs ``envs`` (default all).

        ``x0 (E, 13)``, ``xref (E, 13, N)``, ``r (E, 12, N)``, ``yaw (E, N)``, ``contacts (E, N, 4)``
        for those E envs (``envs`` indexes this object's per-env memory).
        """
        cfg = self.cfg
        N = cfg.horizon
        envs = np.arange(self.num_envs) if envs is None else np.asarray(envs, dtype=int)
        E = envs.size
        contacts = np.asarray(contacts, dtype=bool).reshape(E, N, 4)
        t0 = time.perf_counter()
        with np.errstate(all="ignore"):
            Hs, Hc, g = condense_blocks(self.mass, self.inertia_b, cfg, x0, xref, r, yaw, self.q, cfg.alpha)
        self.build_times.append(time.perf_counter() - t0)
        finite = (np.isfinite(x0).all(1) & np.isfinite(xref).all((1, 2)) & np.isfinite(r).all((1, 2))
                  & np.isfinite(yaw).all(1) & np.isfinite(g).all(1))  # H is finite iff its inputs are
        shifted = np.concatenate([self.prev_u[envs, 1:], self.prev_u[envs, -1:]], axis=1) * contacts[..., None]
        static = self._static(contacts)
        warm = np.where(self.has_prev[envs, None, None, None], shifted, static)
        flat = contacts.reshape(E, -1)
        idxs = [(3 * np.flatnonzero(flat[e])[:, None] + np.arange(3)).reshape(-1) for e in range(E)]
        todo = [e for e in range(E) if finite[e] and idxs[e].size]
        U = np.zeros((E, N * NU))
        ok = np.zeros(E, dtype=bool)
        status = ["no stance foot in the horizon" if finite[e] else "non-finite QP data" for e in range(E)]
        t1 = time.perf_counter()
        for attempt in (0, 1):  # warm start, then one cold retry of the failures
            if not todo:
                break
            jobs = []
            for e in todo:
                idx = idxs[e]
                sel = np.ix_(idx, idx)
                x_ws = np.clip(warm[e].reshape(-1)[idx], -cfg.mu * cfg.fz_max, cfg.fz_max) if attempt == 0 else None
                jobs.append((Hs[e][sel] + Hc[sel], g[e, idx], idx.size // 3, x_ws))
            solved = self._solve_many(jobs)
            failed = []
            solved_status = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
            for e, (x, st) in zip(todo, solved):
                # 1 mN grid: proxsuite's dense solver returns bit-different solutions for bit-identical
                # inputs (up to ~1e-9 N, depending on memory addresses; docs/eval.md), and the closed loop would
                # amplify them; rounded, the same inputs give the same forces in any process.
                x = np.round(x, FORCE_DECIMALS)
                status[e] = "PROXQP_SOLVED" if st == solved_status else str(st).split(".")[-1]
                if st == solved_status and self._violation(x) < 1.0:
                    ok[e] = True
                    U[e, idxs[e]] = x
                else:
                    failed.append(e)
            if attempt == 0:
                self.retry_count[envs[failed]] += 1
            todo = failed
        self.solve_times.append(time.perf_counter() - t1)
        self.last_status = status
        forces = U.reshape(E, N, 4, 3)
        bad = np.flatnonzero(~ok)
        if bad.size:
            forces[bad] = self._fallback(envs[bad], contacts[bad], shifted[bad], static[bad])
        self.prev_u[envs] = forces
        self.has_prev[envs] = True
        return forces, ok

    def _violation(self, x: np.ndarray) -> float:
        """Largest constraint violation [N] of stance forces ``x (3 nf,)`` (inf if non-finite)."""
        f = x.reshape(-1, 3)
        if not np.isfinite(f).all():
            return np.inf
        cone = f @ friction_rows(self.cfg.mu, self.cfg.friction_cone).T
        return float(max(0.0, cone.max(), (f[:, 2] - self.cfg.fz_max).max(), (self.cfg.fz_min - f[:, 2]).max()))

    def _solve_many(self, jobs) -> list:
        """Solve QPs ``(H, g, nf, x_warm or None)``; returns ``(x, status)`` per QP, in order."""
        if self.backend == "batchqp":
            return self._solve_batchqp(jobs)
        n = min(self._threads(), len(jobs))
        if n <= 1:
            return self._solve_chunk(jobs)
        if self._pool is None or self._pool_size != n:
            from concurrent.futures import ThreadPoolExecutor
            if self._pool is not None:
                self._pool.shutdown()
            self._pool, self._pool_size = ThreadPoolExecutor(n, thread_name_prefix="mpc-qp"), n
        parts = list(self._pool.map(self._solve_chunk, [jobs[i::n] for i in range(n)]))
        out = [None] * len(jobs)
        for i, part in enumerate(parts):
            out[i::n] = part
        return out

    def _solve_chunk(self, jobs) -> list:
        """One thread's share: ``proxsuite.proxqp.dense.solve_no_gil`` (setup and solve without the GIL)."""
        cfg = self.cfg
        IG = proxsuite.proxqp.InitialGuess
        out = []
        for H, g, nf, x_ws in jobs:
            C, lo, hi = self._constraints(nf)
            res = proxsuite.proxqp.dense.solve_no_gil(
                H, g, None, None, C, lo, hi, x_ws, None, None, eps_abs=cfg.eps_abs, eps_rel=0.0,
                max_iter=cfg.max_iter, initial_guess=IG.WARM_START if x_ws is not None else IG.NO_INITIAL_GUESS,
                compute_preconditioner=cfg.precondition)
            out.append((np.array(res.x), res.info.status))
        return out

    def _solve_batchqp(self, jobs) -> list:
        """The same QPs built in place in a ``BatchQP`` and solved by ``solve_in_parallel`` (OpenMP)."""
        cfg = self.cfg
        IG = proxsuite.proxqp.InitialGuess
        batch = proxsuite.proxqp.dense.BatchQP(len(jobs))
        for H, g, nf, x_ws in jobs:
            C, lo, hi = self._constraints(nf)
            qp = batch.init_qp_in_place(3 * nf, 0, 5 * nf)
            st = qp.settings
            st.eps_abs, st.eps_rel, st.max_iter = cfg.eps_abs, 0.0, cfg.max_iter
            st.eps_primal_inf = st.eps_dual_inf = cfg.eps_primal_inf
            st.initial_guess = IG.WARM_START_WITH_PREVIOUS_RESULT if x_ws is not None else IG.NO_INITIAL_GUESS
            qp.init(H, g, None, None, C, lo, hi, compute_preconditioner=cfg.precondition)
            if x_ws is not None:
                qp.results.x[:] = x_ws
                qp.results.z[:] = 0.0
        proxsuite.proxqp.dense.solve_in_parallel(batch, self._threads())
        return [(np.array(batch.get(i).results.x), batch.get(i).results.info.status) for i in range(len(jobs))]

    def _static(self, contacts: np.ndarray) -> np.ndarray:
        n = contacts.sum(-1, keepdims=True).clip(1)
        f = np.zeros(contacts.shape + (3,))
        f[..., 2] = contacts * self.mass * GRAVITY / n
        return f

    def _fallback(self, envs, contacts, shifted, static) -> np.ndarray:
        """Per env: previous solution shifted (if any and it carries > 30 % of the weight), else static."""
        cfg = self.cfg
        use_shift = self.has_prev[envs] & np.isfinite(shifted).all((1, 2, 3)) \
            & (shifted[:, 0, :, 2].sum(-1) > 0.3 * self.mass * GRAVITY)
        self.fail_count[envs] += 1
        self.fallback_shift_count[envs[use_shift]] += 1
        self.fallback_static_count[envs[~use_shift]] += 1
        f = np.where(use_shift[:, None, None, None], np.nan_to_num(shifted), static)
        c = contacts[..., None]
        lo = c * np.array([-cfg.mu * cfg.fz_max, -cfg.mu * cfg.fz_max, cfg.fz_min])
        hi = c * np.array([cfg.mu * cfg.fz_max, cfg.mu * cfg.fz_max, cfg.fz_max])
        return project_to_cone(np.clip(f, lo, hi), cfg.mu, cfg.friction_cone)
