"""Left-right mirror data augmentation for rsl-rl's PPO (``PPOConfig.symmetry``).

The Go2 and the task are symmetric about the base's x-z plane: a mirrored state with mirrored
goals calls for the mirrored action. With augmentation on, every PPO mini-batch also carries the
mirrored copy of each sample (rsl-rl's ``Symmetry`` extension; Mittal et al., ICRA 2024), so the
policy learns left and right turns from the same experience. How each observation term mirrors is
part of its entry in :mod:`smoothturn.obs`.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict

from smoothturn import obs as obs_mod


def _mirror(x: torch.Tensor, perm_sign) -> torch.Tensor:
    perm, sign = perm_sign
    return x[..., torch.as_tensor(perm)] * torch.as_tensor(sign, dtype=x.dtype)


def mirror_augmentation(env, obs: TensorDict | None = None, actions: torch.Tensor | None = None):
    """rsl-rl ``data_augmentation_func``: ``[original; mirrored]`` along the batch for the
    observation groups (``env.mirror_maps``) and the actions (:data:`obs.ACTION_MIRROR`)."""
    out_obs = None
    if obs is not None:
        groups = {k: torch.cat([obs[k], _mirror(obs[k], env.mirror_maps[k])], dim=0) for k in obs.keys()}
        out_obs = TensorDict(groups, batch_size=[2 * obs.batch_size[0]], device=obs.device)
    out_act = None if actions is None else torch.cat([actions, _mirror(actions, obs_mod.ACTION_MIRROR)], dim=0)
    return out_obs, out_act
