"""The batched convex-MPC solver: B envs' condensed SRB QPs (:mod:`.srb`), solved by proxsuite, with fallbacks.

Per env only the *stance* forces are decision variables: the rows and columns of swing forces are
dropped from H and g, which fixes them at 0 without degenerate ``l = u`` bounds and leaves 60–75 of
the 120 variables. Per stance foot and step there are four friction-pyramid rows and one
normal-force row ``fz_min ≤ f_z ≤ fz_max`` (rows of the inequality matrix rather than box bounds,
because QPs built in place in a ``proxsuite.proxqp.dense.BatchQP`` have no box constraints; the
tangential bounds ``|f_x|, |f_y| ≤ μ fz_max`` follow from the pyramid and ``f_z ≤ fz_max``). Each
env's primal is warm-started with its own previous solution shifted by one step.

Failures stay per env: an env whose QP data are non-finite, whose solve does not report
``PROXQP_SOLVED``, or whose result is non-finite or violates the constraints by more than 1 N gets
one cold retry, then the fallback: its previous solution shifted by one step (if it carries > 30 %
of the weight), masked to the current contact schedule, clipped to the bounds and projected into
the pyramid; else the static stance ``m g / n_stance`` on every stance foot. Both are counted
(``fail_count``, ``retry_count``, ``fallback_shift_count``, ``fallback_static_count``).
"""
from __future__ import annotations

import functools
import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import proxsuite

from .srb import GRAVITY, NU, MPCConfig, build_qp_function, condense_blocks, friction_rows, project_to_cone

#: Decimals [N] the stance forces of every solved QP are rounded to: 1 mN, the solver's own accuracy
#: (``MPCConfig.eps_abs``). proxsuite's dense solver returns solutions that differ by up to ~7e-10 N for
#: the same QP at another memory address; rounded, the same inputs give the same forces in any process
#: (a 1 µN grid still let ~0.009 rounding-boundary crossings per episode through, 1 mN ~1e-5).
FORCE_DECIMALS = 3
QP_BACKENDS = ("threads", "batchqp")


@functools.lru_cache(maxsize=64)
def stance_constraints(mu: float, cone: str, fz_min: float, fz_max: float, nf: int):
    """``C (5 nf, 3 nf)``, lower and upper bounds: friction pyramid and normal-force rows per foot-step."""
    blk = np.vstack([friction_rows(mu, cone), [0.0, 0.0, 1.0]])
    C = np.kron(np.eye(nf), blk)
    lo = np.tile([-1e20, -1e20, -1e20, -1e20, fz_min], nf)
    hi = np.tile([0.0, 0.0, 0.0, 0.0, fz_max], nf)
    return C, lo, hi


def torque_constraints(base, A: np.ndarray, b: np.ndarray):
    """``base`` (``C, lo, hi`` of :func:`stance_constraints` for nf foot-steps) with the torque rows
    ``−b ≤ A_i f_i ≤ b`` of each foot-step i appended (``A (nf, 3, 3)``, ``b (nf, 3)``)."""
    C0, lo0, hi0 = base
    nf = A.shape[0]
    T = np.zeros((nf, 3, nf, 3))
    T[np.arange(nf), :, np.arange(nf), :] = A
    bound = b.reshape(-1)
    return np.vstack([C0, T.reshape(3 * nf, 3 * nf)]), np.r_[lo0, -bound], np.r_[hi0, bound]


def _row_violation(x: np.ndarray, cons) -> float:
    """Largest violation of ``lo ≤ C x ≤ hi`` (inf if non-finite)."""
    C, lo, hi = cons
    y = C @ x
    return float(max(0.0, (y - hi).max(), (lo - y).max())) if np.isfinite(y).all() else np.inf


def within_torque(f: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Forces ``f (E, N, 4, 3)`` with each foot's scaled down (direction kept) until ``|A_leg f| ≤ b_leg``
    (``A (E, 4, 3, 3)``, ``b (E, 4, 3)``): within the friction cone and the torque bounds at once."""
    tau = np.abs((A[:, None] @ f[..., None])[..., 0])  # (E, N, 4, 3)
    scale = np.minimum(1.0, (b[:, None] / np.maximum(tau, 1e-12)).min(-1))
    return f * scale[..., None]


class BatchedConvexMPC:
    """The condensed SRB MPC for B envs: one (H, g) build per tick, one parallel solve.

    The envs' QPs of one tick are solved in parallel by ``threads`` threads (0: all cores), with
    one of two proxsuite paths (``backend``):

    * ``"threads"`` (default): ``proxsuite.proxqp.dense.solve_no_gil`` on a thread pool, each thread
      setting up and solving its share of the QPs without holding the GIL;
    * ``"batchqp"``: the QPs built in place in a ``proxsuite.proxqp.dense.BatchQP`` and solved by
      ``solve_in_parallel``; its ``init`` runs serially in the calling thread
      (``benchmarks/bench_mpc.py --batch`` times both).

    ``MPCConfig.qp_builder`` picks how (H, g) are built (numpy structured condensing or the CasADi
    definition); the bounds, the solve and the fallbacks are the same for both.
    """

    def __init__(self, mass: float, inertia_b: np.ndarray, cfg: MPCConfig | None = None, threads: int = 0,
                 backend: str = "threads"):
        cfg = MPCConfig() if cfg is None else cfg
        if backend not in QP_BACKENDS:
            raise ValueError(f"unknown QP backend {backend!r}; expected one of {QP_BACKENDS}")
        self.backend = backend
        self._pool: ThreadPoolExecutor | None = None
        self._pool_size = 0
        self.cfg = cfg
        self.mass = float(mass)
        self.inertia_b = np.asarray(inertia_b, dtype=float)
        self.threads = int(threads)
        self.q = np.r_[np.asarray(cfg.q_weights, dtype=float), 0.0]
        self.qp_function = build_qp_function(self.mass, self.inertia_b, cfg) if cfg.qp_builder == "casadi" else None
        self.num_envs = 0
        self.resize(1)
        self.last_status: list[str] = []
        self.solve_times: list[float] = []  #: wall seconds per batched solve (all envs of a tick)
        self.build_times: list[float] = []  #: wall seconds per (H, g) build (all envs of a tick)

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
        n = self.threads if self.threads > 0 else (os.cpu_count() or 1)
        cap = os.environ.get("SMOOTHTURN_THREADS", "")
        return max(1, min(n, int(cap))) if cap.isdigit() else n

    def matrices(self, x0, xref, r, yaw, disturbance=None):
        """``(Hs (E, 12N, 12N), Hc (12N, 12N), g (E, 12N))`` with each env's H = Hs[e] + Hc, from the
        configured builder (``"casadi"``: Hc = 0); ``disturbance (E, 6)`` or None (:func:`.srb.condense_blocks`)."""
        cfg = self.cfg
        if self.qp_function is None:
            return condense_blocks(self.mass, self.inertia_b, cfg, x0, xref, r, yaw, self.q, cfg.alpha, disturbance)
        n = cfg.horizon * NU
        E = x0.shape[0]
        d = np.zeros((E, 6)) if disturbance is None else disturbance
        Hs, g = np.empty((E, n, n)), np.empty((E, n))
        for e in range(E):
            H_e, g_e = self.qp_function(x0[e], xref[e], r[e], yaw[e], self.q, cfg.alpha, d[e])
            Hs[e], g[e] = np.asarray(H_e), np.asarray(g_e).reshape(-1)
        return Hs, np.zeros((n, n)), g

    def solve(self, x0: np.ndarray, xref: np.ndarray, r: np.ndarray, yaw: np.ndarray, contacts: np.ndarray,
              envs=None, disturbance=None, torque=None, mu=None) -> tuple[np.ndarray, np.ndarray]:
        """Forces ``(E, N, 4, 3)`` [N, world] and ``ok (E,)`` for the envs ``envs`` (default all).

        ``x0 (E, 13)``, ``xref (E, 13, N)``, ``r (E, 12, N)`` foot − CoM [m, world], ``yaw (E, N)``,
        ``contacts (E, N, 4)`` bool stance schedule, for those E envs (``envs`` indexes this
        object's per-env memory). ``ok[e]`` False: env e got the fallback. ``disturbance (E, 6)``:
        constant accelerations in the dynamics (:func:`.srb.condense_blocks`); ``torque``: ``(A (E, 4,
        3, 3), b (E, 4, 3))`` of :func:`.robust.torque_rows`, the rows ``|A_leg f| ≤ b_leg`` added for
        every stance foot-step (and the fallback's forces scaled into them). ``mu (E,)``: each env's friction
        coefficient of the pyramid (default ``MPCConfig.mu`` for all).
        """
        N = self.cfg.horizon
        envs = np.arange(self.num_envs) if envs is None else np.asarray(envs, dtype=int)
        E = envs.size
        contacts = np.asarray(contacts, dtype=bool).reshape(E, N, 4)
        t0 = time.perf_counter()
        with np.errstate(all="ignore"):
            Hs, Hc, g = self.matrices(x0, xref, r, yaw, disturbance)
        self.build_times.append(time.perf_counter() - t0)
        finite = (np.isfinite(x0).all(1) & np.isfinite(xref).all((1, 2)) & np.isfinite(r).all((1, 2))
                  & np.isfinite(yaw).all(1) & np.isfinite(g).all(1))  # H is finite iff its inputs are
        shifted = np.concatenate([self.prev_u[envs, 1:], self.prev_u[envs, -1:]], axis=1) * contacts[..., None]
        static = self._static(contacts)
        warm = np.where(self.has_prev[envs, None, None, None], shifted, static)
        t1 = time.perf_counter()
        mu = np.full(E, self.cfg.mu) if mu is None else np.broadcast_to(np.asarray(mu, dtype=float), (E,))
        U, ok = self._solve_envs(envs, Hs, Hc, g, warm, contacts, finite, torque, mu)
        self.solve_times.append(time.perf_counter() - t1)
        forces = U.reshape(E, N, 4, 3)
        bad = np.flatnonzero(~ok)
        if bad.size:
            forces[bad] = self._fallback(envs[bad], contacts[bad], shifted[bad], static[bad], mu[bad])
            if torque is not None:
                forces[bad] = within_torque(forces[bad], torque[0][bad], torque[1][bad])
        self.prev_u[envs] = forces
        self.has_prev[envs] = True
        return forces, ok

    def _solve_envs(self, envs, Hs, Hc, g, warm, contacts, finite, torque, mu) -> tuple[np.ndarray, np.ndarray]:
        """Stance-force QPs of every env with finite data: warm-started, then one cold retry of the
        failures. Returns ``U (E, 12N)`` (zeros where not solved) and ``ok (E,)``."""
        cfg = self.cfg
        E = envs.size
        flat = contacts.reshape(E, -1)
        idxs = [(3 * np.flatnonzero(flat[e])[:, None] + np.arange(3)).reshape(-1) for e in range(E)]
        todo = [e for e in range(E) if finite[e] and idxs[e].size]
        U = np.zeros((E, g.shape[1]))
        ok = np.zeros(E, dtype=bool)
        status = ["no stance foot in the horizon" if finite[e] else "non-finite QP data" for e in range(E)]
        solved_status = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
        for attempt in (0, 1):  # warm start, then one cold retry of the failures
            if not todo:
                break
            jobs = []
            for e in todo:
                idx = idxs[e]
                sel = np.ix_(idx, idx)
                x_ws = np.clip(warm[e].reshape(-1)[idx], -mu[e] * cfg.fz_max, cfg.fz_max) if attempt == 0 else None
                legs = np.flatnonzero(flat[e]) % 4
                cons = self._constraints(idx.size // 3, mu[e]) if torque is None else \
                    torque_constraints(self._constraints(idx.size // 3, mu[e]), torque[0][e, legs], torque[1][e, legs])
                jobs.append((Hs[e][sel] + Hc[sel], g[e, idx], cons, x_ws))
            failed = []
            for e, (x, st), job in zip(todo, self._solve_many(jobs), jobs, strict=True):
                # 1 mN grid: proxsuite's dense solver returns bit-different solutions for bit-identical
                # inputs at other memory addresses, and the closed loop would amplify them
                x = np.round(x, FORCE_DECIMALS)
                status[e] = "PROXQP_SOLVED" if st == solved_status else str(st).split(".")[-1]
                within = self._violation(x, mu[e]) < 1.0 and (torque is None or _row_violation(x, job[2]) < 1.0)
                if st == solved_status and within:
                    ok[e] = True
                    U[e, idxs[e]] = x
                else:
                    failed.append(e)
            if attempt == 0:
                self.retry_count[envs[failed]] += 1
            todo = failed
        self.last_status = status
        return U, ok

    def _violation(self, x: np.ndarray, mu: float) -> float:
        """Largest constraint violation [N] of stance forces ``x (3 nf,)`` (inf if non-finite)."""
        f = x.reshape(-1, 3)
        if not np.isfinite(f).all():
            return np.inf
        cone = f @ friction_rows(mu, self.cfg.friction_cone).T
        return float(max(0.0, cone.max(), (f[:, 2] - self.cfg.fz_max).max(), (self.cfg.fz_min - f[:, 2]).max()))

    def _constraints(self, nf: int, mu: float):
        cfg = self.cfg
        return stance_constraints(float(mu), cfg.friction_cone, cfg.fz_min, cfg.fz_max, nf)

    def _solve_many(self, jobs) -> list:
        """Solve QPs ``(H, g, (C, lo, hi), x_warm or None)``; returns ``(x, status)`` per QP, in order."""
        if self.backend == "batchqp":
            return self._solve_batchqp(jobs)
        n = min(self._threads(), len(jobs))
        if n <= 1:
            return self._solve_chunk(jobs)
        if self._pool is None or self._pool_size != n:
            if self._pool is not None:
                self._pool.shutdown()
            self._pool, self._pool_size = ThreadPoolExecutor(n, thread_name_prefix="mpc-qp"), n
        parts = list(self._pool.map(self._solve_chunk, [jobs[i::n] for i in range(n)]))
        out: list = [None] * len(jobs)
        for i, part in enumerate(parts):
            out[i::n] = part
        return out

    def _solve_chunk(self, jobs) -> list:
        """One thread's share: ``proxsuite.proxqp.dense.solve_no_gil`` (setup and solve without the GIL).

        No preconditioning: on recorded track QPs proxsuite's Ruiz equilibration changed neither the
        iterations nor the solutions (within 1 mN) and cost 28 % of the solve time."""
        cfg = self.cfg
        IG = proxsuite.proxqp.InitialGuess
        out = []
        for H, g, (C, lo, hi), x_ws in jobs:
            res = proxsuite.proxqp.dense.solve_no_gil(
                H, g, None, None, C, lo, hi, x_ws, None, None, eps_abs=cfg.eps_abs, eps_rel=0.0,
                max_iter=cfg.max_iter, initial_guess=IG.WARM_START if x_ws is not None else IG.NO_INITIAL_GUESS,
                compute_preconditioner=False)
            out.append((np.array(res.x), res.info.status))
        return out

    def _solve_batchqp(self, jobs) -> list:
        """The same QPs built in place in a ``BatchQP`` and solved by ``solve_in_parallel`` (OpenMP)."""
        cfg = self.cfg
        IG = proxsuite.proxqp.InitialGuess
        batch = proxsuite.proxqp.dense.BatchQP(len(jobs))
        for H, g, (C, lo, hi), x_ws in jobs:
            qp = batch.init_qp_in_place(C.shape[1], 0, C.shape[0])
            st = qp.settings
            st.eps_abs, st.eps_rel, st.max_iter = cfg.eps_abs, 0.0, cfg.max_iter
            st.eps_primal_inf = st.eps_dual_inf = cfg.eps_primal_inf
            st.initial_guess = IG.WARM_START_WITH_PREVIOUS_RESULT if x_ws is not None else IG.NO_INITIAL_GUESS
            qp.init(H, g, None, None, C, lo, hi, compute_preconditioner=False)
            if x_ws is not None:
                qp.results.x[:] = x_ws
                qp.results.z[:] = 0.0
        proxsuite.proxqp.dense.solve_in_parallel(batch, self._threads())
        return [(np.array(batch.get(i).results.x), batch.get(i).results.info.status) for i in range(len(jobs))]

    def _static(self, contacts: np.ndarray) -> np.ndarray:
        """``(..., 4, 3)``: the weight shared by the stance feet of ``contacts (..., 4)``."""
        n = contacts.sum(-1, keepdims=True).clip(1)
        f = np.zeros(contacts.shape + (3,))
        f[..., 2] = contacts * self.mass * GRAVITY / n
        return f

    def _fallback(self, envs, contacts, shifted, static, mu) -> np.ndarray:
        """Per env: previous solution shifted (if any and it carries > 30 % of the weight), else static."""
        cfg = self.cfg
        use_shift = self.has_prev[envs] & np.isfinite(shifted).all((1, 2, 3)) \
            & (shifted[:, 0, :, 2].sum(-1) > 0.3 * self.mass * GRAVITY)
        self.fail_count[envs] += 1
        self.fallback_shift_count[envs[use_shift]] += 1
        self.fallback_static_count[envs[~use_shift]] += 1
        f = np.where(use_shift[:, None, None, None], np.nan_to_num(shifted), static)
        c = contacts[..., None]
        m = np.asarray(mu, dtype=float)[:, None, None, None]
        lo = c * np.concatenate([-m * cfg.fz_max, -m * cfg.fz_max, np.full_like(m, cfg.fz_min)], axis=-1)
        hi = c * np.concatenate([m * cfg.fz_max, m * cfg.fz_max, np.full_like(m, cfg.fz_max)], axis=-1)
        return project_to_cone(np.clip(f, lo, hi), m, cfg.friction_cone)
