"""PPO training of SmoothTurn and the single-goal baseline with rsl-rl (``smoothturn train``).

The loop is rsl-rl's own ``OnPolicyRunner.learn``. :class:`TrainingRunner` adds what rsl-rl does
not know about: the curriculum state, sample and wall-clock counters and the env configuration in
every checkpoint (so a resumed run continues where it stopped), and :class:`ProgressLogger` adds
one progress line per iteration with a time breakdown and ``progress.csv`` beside rsl-rl's
TensorBoard scalars. Every rsl-rl setting in :meth:`PPOConfig.to_rsl_rl` acts as rsl-rl documents
it (``save_interval``: iterations between checkpoints; ``check_for_nan``: stop on a non-finite
observation or reward).

Run directory ``--out DIR``: ``model_<it>.pt`` every ``save_interval`` iterations and at the end
(rsl-rl's checkpoints, written atomically), ``checkpoint.pt`` (the latest of them, what
``--resume`` reads), ``config.json``, ``progress.csv`` (one row per iteration), TensorBoard event
files, and after the run ``policy.pt`` + ``policy.json`` (the export), ``policy.onnx`` (the same
network, :mod:`smoothturn.rl.export`) and ``training_curve.png``.
"""
from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import shutil
import signal
import threading
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import torch
from rsl_rl.runners import OnPolicyRunner

from smoothturn import obs as obs_mod
from smoothturn.fileio import atomic_path
from smoothturn.policy_meta import PolicyMeta
from smoothturn.rl.curves import plot_curve
from smoothturn.rl.env import EnvConfig, NavEnv
from smoothturn.rl.export import export_onnx
from smoothturn.rl.probe import PROBE_FIELDS, ProbeConfig, run_probe
from smoothturn.tracks import PAPER_TRACKS


@dataclass(frozen=True)
class PPOConfig:
    """PPO settings (ABS values except epochs/steps, chosen for throughput on 2 CPU cores)."""

    num_steps_per_env: int = 24
    num_learning_epochs: int = 3
    num_mini_batches: int = 4
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    value_loss_coef: float = 1.0
    entropy_coef: float = 0.003
    learning_rate: float = 1e-3
    desired_kl: float = 0.01
    max_grad_norm: float = 1.0
    hidden_dims: tuple[int, ...] = (512, 256, 128)
    init_std: float = 1.0
    save_interval: int = 50  #: iterations between checkpoints (rsl-rl's ``save_interval``)
    #: Left-right mirror data augmentation in every PPO mini-batch (rsl-rl's ``symmetry_cfg``;
    #: :mod:`smoothturn.rl.symmetry`)
    symmetry: bool = False
    #: With ``symmetry``: > 0 learns the mirror symmetry as rsl-rl's mirror loss on the actor, at this
    #: weight, instead of augmenting the batch (the update then sees the rollout's samples only)
    mirror_loss_coeff: float = 0.0

    def __post_init__(self):
        if not self.mirror_loss_coeff >= 0.0:
            raise ValueError(f"PPOConfig.mirror_loss_coeff must be >= 0, got {self.mirror_loss_coeff!r}")
        if self.mirror_loss_coeff > 0.0 and not self.symmetry:
            raise ValueError("PPOConfig.mirror_loss_coeff > 0 needs symmetry = true (it is the mirror symmetry's loss)")

    @classmethod
    def from_dict(cls, d: dict, base: PPOConfig | None = None) -> PPOConfig:
        """``base`` (default: the defaults) with the fields in ``d``; unknown keys are an error."""
        known = {f.name for f in fields(cls)}
        bad = sorted(set(d) - known)
        if bad:
            raise ValueError(f"unknown PPO setting(s) {bad}; known: {sorted(known)}")
        values: dict[str, Any] = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()}
        return replace(base or cls(), **values)

    def to_rsl_rl(self) -> dict:
        model = {"class_name": "MLPModel", "hidden_dims": list(self.hidden_dims), "activation": "elu",
                 "obs_normalization": True}
        return {
            "num_steps_per_env": self.num_steps_per_env,
            "save_interval": self.save_interval,
            "obs_groups": {"actor": ["policy"], "critic": ["critic", "privileged"]},
            "algorithm": {"class_name": "PPO", "num_learning_epochs": self.num_learning_epochs,
                          "num_mini_batches": self.num_mini_batches, "clip_param": self.clip_param,
                          "gamma": self.gamma, "lam": self.lam, "value_loss_coef": self.value_loss_coef,
                          "entropy_coef": self.entropy_coef, "learning_rate": self.learning_rate,
                          "schedule": "adaptive", "desired_kl": self.desired_kl, "max_grad_norm": self.max_grad_norm,
                          "symmetry_cfg": ({"use_data_augmentation": self.mirror_loss_coeff <= 0.0,
                                            "use_mirror_loss": self.mirror_loss_coeff > 0.0,
                                            "mirror_loss_coeff": self.mirror_loss_coeff,
                                            "data_augmentation_func": "smoothturn.rl.symmetry:mirror_augmentation"}
                                           if self.symmetry else None)},
            "actor": {**model, "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": self.init_std}},
            "critic": dict(model),
            "check_for_nan": True,
        }


class StopTraining(Exception):
    """Raised by the logger when ``max_minutes`` is reached; the runner then saves and exports."""


PROGRESS_FIELDS = ["iteration", "samples", "wall_time", "samples_per_s", "mean_reward", "episode_length",
                   "goal_success", "fall_rate", "curriculum_c", "physics_s", "env_s", "update_s", *PROBE_FIELDS]


def budget_spent(run_minutes: float, iteration_minutes: float, max_minutes: float) -> bool:
    """Whether a sitting with a ``max_minutes`` budget stops now: when one more iteration as long as the
    last would end past the budget, so the run's recorded wall time stays within it."""
    return run_minutes + iteration_minutes > max_minutes


def _wrap_logger(logger, runner: TrainingRunner, print_fn, max_minutes: float | None) -> None:
    """Extend rsl-rl's ``Logger`` instance in place: its ``log`` (TensorBoard scalars) still runs,
    its multi-line console block is replaced by the runner's one progress line and CSV row."""
    inner = logger.log

    def log(it, start_it, total_it, collect_time, learn_time, loss_dict, learning_rate, action_std, rnd_weight,
            **kw):
        extras = {}
        for ep in logger.ep_extras:
            for key in ("Episode/episode_len", "Episode/goal_success", "Episode/fall"):
                if key in ep:
                    extras.setdefault(key, []).append(float(ep[key]))
        with contextlib.redirect_stdout(io.StringIO()):
            inner(it, start_it, total_it, collect_time, learn_time, loss_dict, learning_rate, action_std,
                  rnd_weight, **kw)
        runner.after_iteration(it, collect_time, learn_time, {k: float(np.mean(v)) for k, v in extras.items()},
                               action_std, print_fn)
        if max_minutes is not None and budget_spent(runner.run_minutes(), (collect_time + learn_time) / 60,
                                                    max_minutes):
            print_fn(f"stopping: --max-minutes {max_minutes} reached")
            raise StopTraining
        if runner.stop_signal is not None:
            print_fn(f"stopping: {signal.Signals(runner.stop_signal).name} received (saved at iteration {it})")
            raise StopTraining

    logger.log = log


class TrainingRunner(OnPolicyRunner):
    """rsl-rl's ``OnPolicyRunner`` whose checkpoints also hold the curriculum, the sample and
    wall-clock counters and the env configuration, and whose iterations write ``progress.csv``."""

    def __init__(self, env: NavEnv, ppo: PPOConfig, out_dir: Path, print_fn=print,
                 max_minutes: float | None = None, probe: ProbeConfig | None = None):
        super().__init__(env, ppo.to_rsl_rl(), log_dir=str(out_dir), device="cpu")
        _skip_logged_mirror_loss(self.alg)
        self.out_dir = Path(out_dir)
        self.probe = probe if probe is not None and probe.enabled else None
        self._next_probe_s: float | None = None  #: run wall time [s] of the next probe (set by open_csv)
        self.samples, self.wall0 = 0, 0.0
        #: the run this one started from (``train(init=...)``): its checkpoint, iterations, samples, wall time
        self.init_info: dict | None = None
        self.t_start = time.time()
        self.stop_signal: int | None = None  #: set by SIGTERM/SIGHUP: stop (save, export) after this iteration
        _wrap_logger(self.logger, self, print_fn, max_minutes)
        self._csv: TextIO | None = None

    # -------------------------------------------------------------- checkpoints
    def save(self, path: str, infos: dict | None = None) -> None:
        d = self.alg.save()
        d.update(iter=self.current_learning_iteration, infos=infos, samples=self.samples,
                 wall_time=self.wall_time(), curriculum=self.env.curriculum.state_dict(),
                 env_config=self.env.cfg.to_dict(), obs_version=obs_mod.OBS_VERSION, init=self.init_info)
        with atomic_path(Path(path)) as tmp:
            torch.save(d, tmp)
        latest = self.out_dir / "checkpoint.pt"
        if Path(path).resolve() != latest.resolve():
            with atomic_path(latest) as tmp:
                try:
                    os.link(path, tmp)  # the same file, no second copy on disk
                except OSError:  # a file system without hard links
                    shutil.copyfile(path, tmp)
        self.logger.save_model(path, self.current_learning_iteration)

    def load(self, path: str, load_cfg: dict | None = None, strict: bool = True,
             map_location: str | None = None) -> dict:
        ckpt = torch.load(path, weights_only=False, map_location=map_location)
        self.alg.load(ckpt, load_cfg, strict)
        self.env.curriculum.load_state_dict(ckpt["curriculum"])
        self.current_learning_iteration = int(ckpt["iter"]) + 1  # the next iteration to run
        self.samples, self.wall0 = int(ckpt["samples"]), float(ckpt["wall_time"])
        self.init_info = ckpt.get("init")
        return ckpt

    def init_from(self, path: Path, ckpt: dict) -> None:
        """Start from another run's checkpoint ``ckpt`` (read from ``path``): its actor and critic (with
        their observation normalizers and action std) and its curriculum level; a fresh optimizer, and
        the iteration, sample and wall-time counters of this run at 0."""
        try:
            self.alg.load(ckpt, {"actor": True, "critic": True}, True)
        except RuntimeError as exc:  # torch's size-mismatch report: another observation layout or network
            first = str(exc).strip().splitlines()
            raise ValueError(f"--init: {path} does not fit this run's observation layout and network "
                             f"({first[1].strip() if len(first) > 1 else first[0]}); start from a checkpoint "
                             "trained with the same n_lookahead, actor_time_left and hidden_dims") from None
        if "curriculum" in ckpt:
            self.env.curriculum.load_state_dict(ckpt["curriculum"])
        self.init_info = {"checkpoint": str(path), "iterations": int(ckpt["iter"]) + 1,
                          "samples": int(ckpt.get("samples", 0)),
                          "wall_time_s": round(float(ckpt.get("wall_time", 0.0)), 1)}

    # -------------------------------------------------------------- progress
    def run_minutes(self) -> float:
        return (time.time() - self.t_start) / 60

    def wall_time(self) -> float:
        return self.wall0 + (time.time() - self.t_start)

    def open_csv(self, resume_from: int | None) -> None:
        path = self.out_dir / "progress.csv"
        if self.probe is not None:
            every = self.probe.every_minutes * 60
            self._next_probe_s = (self.wall_time() // every + 1) * every
        if resume_from is not None and path.exists():
            truncate_progress(path, resume_from)
            self._csv = path.open("a", newline="")
        else:
            self._csv = path.open("w", newline="")
            csv.DictWriter(self._csv, fieldnames=PROGRESS_FIELDS).writeheader()

    def close(self) -> None:
        if self._csv is not None:
            self._csv.close()
        if self.logger.writer is not None:
            self.logger.writer.close()

    def after_iteration(self, it, collect_time, learn_time, extras, action_std, print_fn) -> None:
        n = self.cfg["num_steps_per_env"] * self.env.num_envs
        self.samples += n
        phys = self.env.pop_physics_time()
        rew = float(np.mean(self.logger.rewbuffer)) if len(self.logger.rewbuffer) else float("nan")
        total = collect_time + learn_time
        row = {"iteration": it + 1, "samples": self.samples, "wall_time": round(self.wall_time(), 1),
               "samples_per_s": round(n / total), "mean_reward": round(rew, 3),
               "episode_length": round(extras.get("Episode/episode_len", float("nan")), 2),
               "goal_success": round(extras.get("Episode/goal_success", float("nan")), 3),
               "fall_rate": round(extras.get("Episode/fall", float("nan")), 3),
               "curriculum_c": round(self.env.curriculum.c, 3), "physics_s": round(phys, 2),
               "env_s": round(collect_time - phys, 2), "update_s": round(learn_time, 2)}
        row.update(self.maybe_probe(it, print_fn))
        if self._csv is not None:  # open_csv() ran (train() opens it before learning)
            csv.DictWriter(self._csv, fieldnames=PROGRESS_FIELDS).writerow(row)
            self._csv.flush()
        print_fn(f"it {it + 1:5d} | {self.samples / 1e6:7.2f} M | {row['samples_per_s']:6d} sps "
                 f"(phys {phys:.1f}s env {row['env_s']:.1f}s upd {learn_time:.1f}s) | R {rew:8.2f} | "
                 f"len {row['episode_length']:5.2f}s | goal {row['goal_success']:.3f} | "
                 f"fall {row['fall_rate']:.3f} | c {self.env.curriculum.c:.2f} | "
                 f"std {float(action_std.detach().mean()):.2f}")

    def maybe_probe(self, it: int, print_fn) -> dict:
        """The track probe's columns (:mod:`smoothturn.rl.probe`) when its wall interval has passed, else ``{}``."""
        if self.probe is None or self._next_probe_s is None or self.wall_time() < self._next_probe_s:
            return {}
        every = self.probe.every_minutes * 60
        self._next_probe_s = (self.wall_time() // every + 1) * every
        d = self.out_dir / "probe"
        d.mkdir(exist_ok=True)
        write_policy(d, self, self.env.cfg, {"iterations": it + 1, "samples": self.samples,
                                             "wall_time_s": round(self.wall_time(), 1),
                                             "curriculum_c": self.env.curriculum.c})
        cols = run_probe(d, self.probe)
        writer = self.logger.writer
        for k, v in cols.items():
            if writer is not None and v is not None and k != "probe_s":
                writer.add_scalar(f"Track/{k}", v, it)
        times = " ".join(f"{t} {cols[f'time_{t}'] or '-'}/{100 * (cols[f'fr_{t}'] or 0.0):.0f}%" for t in PAPER_TRACKS)
        print_fn(f"probe at {self.wall_time() / 60:.1f} min ({self.probe.episodes} episodes, seed "
                 f"{self.probe.seed}, time s / falls): {times} [{cols['probe_s']:.0f} s]")
        return cols


def _skip_logged_mirror_loss(alg) -> None:
    """With mirror augmentation and no mirror loss, rsl-rl's PPO still runs the actor once more on the
    augmented mini-batch to log the mirror loss, a forward pass that no gradient uses (skipping it gives
    10 % more samples/s on 2 CPU threads, ``benchmarks/bench_levers.py``). Skip it: the update's
    arithmetic, and so the weights, are unchanged."""
    sym = getattr(alg, "symmetry", None)
    if sym is not None and sym.use_data_augmentation and not sym.use_mirror_loss:
        sym.compute_loss = lambda actor, batch, original_batch_size: torch.zeros(())


def make_runner(env: NavEnv, ppo: PPOConfig, out_dir: Path, print_fn=print, max_minutes: float | None = None,
                probe: ProbeConfig | None = None):
    """A :class:`TrainingRunner` (rsl-rl's ``OnPolicyRunner``) writing to ``out_dir``."""
    return TrainingRunner(env, ppo, out_dir, print_fn, max_minutes, probe)


def export_policy(out_dir: Path, runner, env_cfg: EnvConfig, extra: dict) -> Path:
    """:func:`write_policy`, and from it ``policy.onnx`` (:func:`smoothturn.rl.export.export_onnx`,
    checked against the TorchScript)."""
    write_policy(out_dir, runner, env_cfg, extra)
    export_onnx(out_dir)
    return out_dir / "policy.pt"


def write_policy(out_dir: Path, runner, env_cfg: EnvConfig, extra: dict) -> None:
    """TorchScript policy ``policy.pt`` (obs → action, normalizer inside; rsl-rl's export) and ``policy.json``."""
    runner.export_policy_to_jit(str(out_dir), "policy.pt")
    PolicyMeta.for_training(
        env_cfg.task, env_cfg.n_lookahead, env_cfg.num_goals, env_cfg.actor_time_left, env_cfg.sim.control_dt,
        env_cfg.action_clip, env_cfg.episode_length_s, env_cfg.thresholds, env_cfg.threshold_mix, **extra,
    ).write(out_dir)


def export_checkpoint(run_dir: str | Path, checkpoint: str | Path, out_dir: str | Path) -> Path:
    """Export one checkpoint of a run (e.g. ``model_300.pt`` while the run goes on) to ``out_dir``:
    ``policy.pt``, ``policy.json``, ``policy.onnx``, as the run's end would write them. The run's
    ``config.json`` gives the environment and PPO settings."""
    run_dir, out = Path(run_dir), Path(out_dir)
    ckpt_path = Path(checkpoint) if Path(checkpoint).is_absolute() or Path(checkpoint).exists() \
        else run_dir / checkpoint
    cfg_path = run_dir / "config.json"
    if not cfg_path.exists() or not ckpt_path.exists():
        raise FileNotFoundError(f"export: need {cfg_path} and {ckpt_path}")
    cfg = json.loads(cfg_path.read_text())
    env_cfg = EnvConfig.from_dict({**cfg["env"], "num_envs": 4}, base=EnvConfig.for_task(cfg["task"]))
    ppo = PPOConfig.from_dict(cfg["ppo"])
    out.mkdir(parents=True, exist_ok=True)
    env = NavEnv(env_cfg, gamma=ppo.gamma)
    runner = make_runner(env, ppo, out, print_fn=lambda s: None)
    ckpt = runner.load(str(ckpt_path))
    try:
        return export_policy(out, runner, env_cfg, {
            "iterations": int(ckpt["iter"]) + 1, "samples": runner.samples,
            "wall_time_s": round(float(ckpt["wall_time"]), 1), "curriculum_c": env.curriculum.c,
            "seed": cfg.get("seed"), "checkpoint": ckpt_path.name})
    finally:
        runner.close()


def truncate_progress(csv_path: Path, last_iteration: int) -> None:
    """Drop rows after ``last_iteration`` (written after the checkpoint a resumed run starts from)."""
    rows = list(csv.DictReader(csv_path.open()))
    if not rows:
        return
    keep = {}
    for r in rows:
        if int(r["iteration"]) <= last_iteration:
            keep[int(r["iteration"])] = r
    with csv_path.open("w", newline="") as f:  # today's columns: a run from before the probe gains them empty
        w = csv.DictWriter(f, fieldnames=PROGRESS_FIELDS, restval="", extrasaction="ignore")
        w.writeheader()
        w.writerows(keep[k] for k in sorted(keep))


def train(task: str, out_dir: str | Path, num_envs: int = 1024, iterations: int = 1000, seed: int = 0,
          resume: bool = False, ppo: PPOConfig = PPOConfig(), nthread: int = 0, torch_threads: int | None = None,
          max_minutes: float | None = None, env_overrides: dict | None = None, print_fn=print,
          probe: ProbeConfig | None = None, init: str | Path | None = None) -> dict:
    """Train ``task`` ("smoothturn" | "baseline") for ``iterations`` more PPO iterations.

    ``env_overrides`` are :meth:`EnvConfig.from_dict` fields (N, n, thresholds, rewards, ...). The
    network's initial weights come from ``seed`` (``torch.manual_seed``), so the same command
    gives the same run. With ``resume`` the run continues from ``out_dir/checkpoint.pt`` (model,
    optimizer, curriculum, counters; at most one ``save_interval`` is lost after an interruption);
    its env configuration must be the checkpoint's. ``probe``: the periodic evaluation on the paper's
    tracks (:mod:`smoothturn.rl.probe`; ``None``: none). ``init``: a new run that starts from another
    run's checkpoint (:meth:`TrainingRunner.init_from`; e.g. the shipped policy fine-tuned under new
    randomization); ``policy.json`` records it under ``init``. Returns a summary dict.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if torch_threads:
        torch.set_num_threads(torch_threads)
    ckpt_path = out / "checkpoint.pt"
    ckpt = None
    init_path = None if init is None else Path(init)
    if init_path is not None and resume:
        raise ValueError("--init starts a new run from another run's checkpoint and --resume continues this "
                         "one; give one of them (a run started with --init resumes with --resume alone)")
    parent = None if init_path is None else _read_init(init_path)
    if resume:
        if not ckpt_path.exists():
            raise FileNotFoundError(f"--resume: no checkpoint at {ckpt_path}")
        ckpt = torch.load(ckpt_path, weights_only=False)
        seed = seed + int(ckpt["iter"]) + 1  # fresh randomness after resuming
    env_cfg = EnvConfig.from_dict({"num_envs": num_envs, "seed": seed, "sim": {"nthread": nthread},
                                   **(env_overrides or {})}, base=EnvConfig.for_task(task))
    if ckpt is not None:
        _check_same_config(ckpt.get("env_config", {}), env_cfg.to_dict(), ckpt_path)
    env = NavEnv(env_cfg, gamma=ppo.gamma)
    torch.manual_seed(seed)
    runner = make_runner(env, ppo, out, print_fn, max_minutes, probe)
    if ckpt is not None:
        runner.load(str(ckpt_path))
        print_fn(f"resumed from {ckpt_path} after iteration {runner.current_learning_iteration} "
                 f"({runner.samples / 1e6:.2f} M samples)")
    elif parent is not None and init_path is not None:
        runner.init_from(init_path, parent)
        print_fn(f"starting from {init_path} ({runner.init_info['iterations']} iterations, "
                 f"{runner.init_info['samples'] / 1e6:.2f} M samples)")
    (out / "config.json").write_text(json.dumps({"task": task, "env": env_cfg.to_dict(), "ppo": asdict(ppo),
                                                 "rsl_rl": ppo.to_rsl_rl(), "seed": seed,
                                                 **({"init": runner.init_info} if runner.init_info else {})},
                                                indent=2, default=str,
                                                allow_nan=False))
    runner.open_csv(runner.current_learning_iteration if ckpt is not None else None)
    previous = _stop_on_signals(runner)
    try:
        runner.learn(iterations)
    except StopTraining:
        runner.save(str(out / f"model_{runner.current_learning_iteration}.pt"))
    except BaseException:
        if runner.logger.tot_timesteps:  # at least one iteration since the start: keep it
            runner.save(str(out / f"model_{runner.current_learning_iteration}.pt"))
        raise
    finally:
        runner.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    done = runner.current_learning_iteration + 1
    summary = {"iterations": done, "samples": runner.samples, "wall_time_s": runner.wall_time(),
               "curriculum_c": env.curriculum.c}
    export_policy(out, runner, env_cfg, {"iterations": done, "samples": runner.samples,
                                         "wall_time_s": round(summary["wall_time_s"], 1),
                                         "curriculum_c": env.curriculum.c, "seed": seed,
                                         **({"init": runner.init_info} if runner.init_info else {})})
    plot_curve(out)
    return summary


def _read_init(path: Path) -> dict:
    """The checkpoint ``--init`` starts from, checked to be one of ``smoothturn train``'s and of this
    observation version."""
    if not path.is_file():
        raise FileNotFoundError(f"--init: no checkpoint at {path}")
    parent = torch.load(path, weights_only=False)
    if not isinstance(parent, dict) or "actor_state_dict" not in parent or "iter" not in parent:
        raise ValueError(f"--init: {path} is not a checkpoint of smoothturn train (checkpoint.pt or model_N.pt)")
    if parent.get("obs_version", obs_mod.OBS_VERSION) != obs_mod.OBS_VERSION:
        raise ValueError(f"--init: {path} has observation version {parent.get('obs_version')}, this version "
                         f"reads {obs_mod.OBS_VERSION}")
    return parent


def _stop_on_signals(runner: TrainingRunner) -> dict:
    """SIGTERM and SIGHUP (``kill``, a closed terminal, a batch system's time limit) end the run like
    ``--max-minutes``: the current iteration finishes, then the runner saves and exports. Returns the
    previous handlers (none are installed outside the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    previous = {}
    for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if sig is not None:
            previous[sig] = signal.signal(sig, lambda signum, frame: setattr(runner, "stop_signal", signum))
    return previous


def _check_same_config(saved: dict, now: dict, where: Path) -> None:
    """A resumed run keeps its configuration (only the seed moves on; the thread count is the
    machine's, not the run's: a run may resume with more or fewer ``--threads``). Both sides are
    read as :meth:`EnvConfig.from_dict` reads them, so a setting the saved run does not name counts
    as its default and a reward function compares by what it names, not by its spelling."""
    def canonical(d: dict) -> dict:
        cfg = EnvConfig.from_dict(d, base=EnvConfig.for_task(d.get("task", "smoothturn")))
        cfg = replace(cfg, seed=0, sim=replace(cfg.sim, nthread=0))
        return json.loads(json.dumps(cfg.to_dict(), default=str))

    try:
        a = canonical(saved)
    except ValueError as exc:
        raise ValueError(f"--resume: {where} holds a configuration this version cannot read ({exc}); "
                         "start a new --out") from None
    b = canonical(now)
    keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    if keys:
        raise ValueError(f"--resume: the configuration differs from {where}'s in {keys}; resume with the run's "
                         f"own settings (its config.json) or start a new --out")
