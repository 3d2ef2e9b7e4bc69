"""PPO training of SmoothTurn and the single-goal baseline with rsl-rl (``smoothturn train``).

The loop is rsl-rl's ``OnPolicyRunner`` algorithm stepped by hand so that it can print one
progress line per iteration with a time breakdown, checkpoint on a wall-clock interval (with the
curriculum state, so a resumed run continues where it stopped), and export the inference policy
(TorchScript and ONNX) with its metadata at the end.

Checkpoint layout in ``--out DIR``: ``checkpoint.pt`` (latest; written atomically), ``config.json``,
``progress.csv`` (one row per iteration), ``tb/`` (TensorBoard), and after the run ``policy.pt`` +
``policy.json`` (the export), ``policy.onnx`` (the same network, :mod:`smoothturn.rl.export`) and
``training_curve.png``.
"""
from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from smoothturn import go2
from smoothturn.rl import obs as obs_mod
from smoothturn.rl.env import EnvConfig, NavEnv
from smoothturn.rl.export import export_onnx
from smoothturn.sim import SimConfig

OBS_VERSION = 1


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

    def to_rsl_rl(self) -> dict:
        model = {"class_name": "MLPModel", "hidden_dims": list(self.hidden_dims), "activation": "elu",
                 "obs_normalization": True}
        return {
            "num_steps_per_env": self.num_steps_per_env,
            "save_interval": 10 ** 9,
            "obs_groups": {"actor": ["policy"], "critic": ["critic", "privileged"]},
            "algorithm": {"class_name": "PPO", "num_learning_epochs": self.num_learning_epochs,
                          "num_mini_batches": self.num_mini_batches, "clip_param": self.clip_param,
                          "gamma": self.gamma, "lam": self.lam, "value_loss_coef": self.value_loss_coef,
                          "entropy_coef": self.entropy_coef, "learning_rate": self.learning_rate,
                          "schedule": "adaptive", "desired_kl": self.desired_kl, "max_grad_norm": self.max_grad_norm},
            "actor": {**model, "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": self.init_std}},
            "critic": dict(model),
            "check_for_nan": True,
        }


def make_runner(env: NavEnv, ppo: PPOConfig):
    from rsl_rl.runners import OnPolicyRunner

    return OnPolicyRunner(env, ppo.to_rsl_rl(), log_dir=None, device="cpu")


def save_checkpoint(path: Path, runner, env: NavEnv, it: int, samples: int, wall: float) -> None:
    d = runner.alg.save()
    d.update(iter=it, samples=samples, wall_time=wall, curriculum=env.curriculum.state_dict(),
             env_config=env.cfg.to_dict(), obs_version=OBS_VERSION)
    tmp = path.with_suffix(".tmp")
    torch.save(d, tmp)
    os.replace(tmp, path)


def _thresholds_meta(t) -> dict:
    return {"xy": t.xy, "yaw": t.yaw, "xy_stop": t.xy_stop, "yaw_stop": t.yaw_stop}


def export_policy(out_dir: Path, runner, env_cfg: EnvConfig, extra: dict) -> Path:
    """TorchScript policy ``policy.pt`` (obs → action, normalizer inside), ``policy.json``, and from
    those ``policy.onnx`` (:func:`smoothturn.rl.export.export_onnx`, checked against the TorchScript)."""
    policy = runner.alg.get_policy().as_jit().to("cpu").eval()
    scripted = torch.jit.script(policy)
    scripted.save(str(out_dir / "policy.pt"))
    meta = {
        "task": env_cfg.task,
        "obs_version": OBS_VERSION,
        "obs_dim": obs_mod.obs_dim(env_cfg.n_lookahead),
        "obs_layout": obs_mod.layout(env_cfg.n_lookahead),
        "n_lookahead": env_cfg.n_lookahead,
        "num_goals": env_cfg.num_goals,
        "default_joint_pos": go2.DEFAULT_JOINT_POS.tolist(),
        "joint_names": list(go2.JOINT_NAMES),
        "kp": obs_mod.KP, "kd": obs_mod.KD, "action_scale": obs_mod.ACTION_SCALE,
        "control_dt": env_cfg.sim.control_dt,
        "ang_vel_scale": obs_mod.ANG_VEL_SCALE, "joint_vel_scale": obs_mod.JOINT_VEL_SCALE,
        "action_clip": env_cfg.action_clip,
        "episode_length_s": env_cfg.episode_length_s,
        "train_thresholds": _thresholds_meta(env_cfg.thresholds),
        "train_threshold_mix": [_thresholds_meta(t) for t in env_cfg.threshold_mix],
        **extra,
    }
    (out_dir / "policy.json").write_text(json.dumps(meta, indent=2))
    export_onnx(out_dir)
    return out_dir / "policy.pt"


def truncate_progress(csv_path: Path, last_iteration: int) -> None:
    """Drop rows after ``last_iteration`` (written after the checkpoint a resumed run starts from)."""
    rows = list(csv.DictReader(csv_path.open()))
    if not rows:
        return
    keep = {}
    for r in rows:
        if int(r["iteration"]) <= last_iteration:
            keep[int(r["iteration"])] = r
    with csv_path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(keep[k] for k in sorted(keep))


def plot_curve(out_dir: Path) -> Path | None:
    path = out_dir / "progress.csv"
    if not path.exists():
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(path.open()))
    if not rows:
        return None
    x = np.array([float(r["samples"]) for r in rows]) / 1e6
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for ax, key, label in zip(axes.flat, ("mean_reward", "goal_success", "curriculum_c", "fall_rate"),
                              ("mean episode reward", "goal success rate", "curriculum c", "fall rate")):
        y = np.array([float(r[key]) if r[key] not in ("", "nan") else np.nan for r in rows])
        ax.plot(x, y)
        ax.set_title(label)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("samples [M]")
    fig.tight_layout()
    out = out_dir / "training_curve.png"
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def train(task: str, out_dir: str | Path, num_envs: int = 1024, iterations: int = 1000, seed: int = 0,
          resume: bool = False, save_every_s: float = 180.0, ppo: PPOConfig = PPOConfig(), nthread: int = 0,
          torch_threads: int | None = None, max_minutes: float | None = None, env_overrides: dict | None = None,
          print_fn=print) -> dict:
    """Train ``task`` ("smoothturn" | "baseline") for ``iterations`` more PPO iterations.

    With ``resume`` the run continues from ``out_dir/checkpoint.pt`` (model, optimizer, curriculum,
    counters) — at most one save interval is lost after an interruption. Returns a summary dict.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if torch_threads:
        torch.set_num_threads(torch_threads)
    ckpt_path = out / "checkpoint.pt"
    ckpt = None
    if resume:
        if not ckpt_path.exists():
            raise FileNotFoundError(f"--resume: no checkpoint at {ckpt_path}")
        ckpt = torch.load(ckpt_path, weights_only=False)
        seed = seed + int(ckpt["iter"]) + 1  # fresh randomness after resuming
    env_cfg = EnvConfig.for_task(task, num_envs=num_envs, seed=seed, sim=SimConfig(nthread=nthread),
                                 **(env_overrides or {}))
    env = NavEnv(env_cfg)
    runner = make_runner(env, ppo)
    it0, samples, wall0 = 0, 0, 0.0
    if ckpt is not None:
        runner.alg.load(ckpt, None, True)
        env.curriculum.load_state_dict(ckpt["curriculum"])
        it0, samples, wall0 = int(ckpt["iter"]), int(ckpt["samples"]), float(ckpt["wall_time"])
        print_fn(f"resumed from {ckpt_path} at iteration {it0} ({samples / 1e6:.2f} M samples)")
    (out / "config.json").write_text(json.dumps({"task": task, "env": env_cfg.to_dict(), "ppo": ppo.to_rsl_rl(),
                                                 "seed": seed}, indent=2, default=str))
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(out / "tb"), purge_step=it0 if it0 else None)
    csv_path = out / "progress.csv"
    fields = ["iteration", "samples", "wall_time", "samples_per_s", "mean_reward", "episode_length", "goal_success",
              "fall_rate", "curriculum_c", "physics_s", "env_s", "update_s"]
    if resume and csv_path.exists():
        truncate_progress(csv_path, it0)
    new_csv = not csv_path.exists() or not resume
    csv_file = csv_path.open("w" if new_csv else "a", newline="")
    csv_w = csv.DictWriter(csv_file, fieldnames=fields)
    if new_csv:
        csv_w.writeheader()

    alg = runner.alg
    alg.train_mode()
    obs = env.get_observations()
    n_steps = ppo.num_steps_per_env
    ep_ret = torch.zeros(env.num_envs)
    last_save = time.time()
    t_start = time.time()
    it = it0
    try:
        for it in range(it0 + 1, it0 + iterations + 1):
            t0 = time.time()
            phys = 0.0
            finished_ret, logs = [], []
            with torch.inference_mode():
                for _ in range(n_steps):
                    actions = alg.act(obs)
                    obs, rew, dones, extras = env.step(actions)
                    phys += env.last_physics_time
                    alg.process_env_step(obs, rew, dones, extras)
                    ep_ret += rew
                    if dones.any():
                        finished_ret.append(ep_ret[dones].clone())
                        ep_ret[dones] = 0
                    if len(extras["log"]) > 1:
                        logs.append(extras["log"])
                alg.compute_returns(obs)
            t1 = time.time()
            loss = alg.update()
            t2 = time.time()
            samples += n_steps * env.num_envs
            wall = wall0 + (t2 - t_start)
            agg = {}
            for lg in logs:
                for k, v in lg.items():
                    agg.setdefault(k, []).append(v)
            agg = {k: float(np.mean(v)) for k, v in agg.items()}
            mean_ret = float(torch.cat(finished_ret).mean()) if finished_ret else float("nan")
            row = {"iteration": it, "samples": samples, "wall_time": round(wall, 1),
                   "samples_per_s": round(n_steps * env.num_envs / (t2 - t0)), "mean_reward": round(mean_ret, 3),
                   "episode_length": round(agg.get("Episode/episode_len", float("nan")), 2),
                   "goal_success": round(agg.get("Episode/goal_success", float("nan")), 3),
                   "fall_rate": round(agg.get("Episode/fall", float("nan")), 3),
                   "curriculum_c": round(env.curriculum.c, 3), "physics_s": round(phys, 2),
                   "env_s": round(t1 - t0 - phys, 2), "update_s": round(t2 - t1, 2)}
            csv_w.writerow(row)
            csv_file.flush()
            for k, v in row.items():
                if k != "iteration" and isinstance(v, (int, float)) and math.isfinite(v):
                    writer.add_scalar(f"train/{k}", v, it)
            for k, v in agg.items():
                writer.add_scalar(k, v, it)
            for k, v in loss.items():
                writer.add_scalar(f"loss/{k}", v, it)
            print_fn(f"it {it:5d} | {samples / 1e6:7.2f} M | {row['samples_per_s']:6d} sps "
                     f"(phys {phys:.1f}s env {row['env_s']:.1f}s upd {row['update_s']:.1f}s) | R {mean_ret:8.2f} | "
                     f"len {row['episode_length']:5.2f}s | goal {row['goal_success']:.3f} | fall {row['fall_rate']:.3f} | "
                     f"c {env.curriculum.c:.2f} | std {float(alg.get_policy().output_std.detach().mean()):.2f}", )
            if time.time() - last_save > save_every_s:
                save_checkpoint(ckpt_path, runner, env, it, samples, wall)
                last_save = time.time()
            if max_minutes is not None and (time.time() - t_start) / 60 > max_minutes:
                print_fn(f"stopping: --max-minutes {max_minutes} reached")
                break
    finally:
        wall = wall0 + (time.time() - t_start)
        if it > it0:
            save_checkpoint(ckpt_path, runner, env, it, samples, wall)
        csv_file.close()
        writer.close()
    export_policy(out, runner, env_cfg, {"iterations": it, "samples": samples, "wall_time_s": round(wall, 1),
                                         "curriculum_c": env.curriculum.c, "seed": seed})
    plot_curve(out)
    return {"iterations": it, "samples": samples, "wall_time_s": wall, "curriculum_c": env.curriculum.c}
