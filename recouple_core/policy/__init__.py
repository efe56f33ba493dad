"""Offline policy learning from play data: IQL and behaviour cloning (docs/method.md §7).

Small torch implementations written here: d3rlpy 2.8.1 cannot be installed beside our torch
2.13 and gymnasium ≥ 1.1, and TorchRL's IQL actor is not the release's (docs/offline_rl.md).
"""

from recouple_core.policy.bc import BC, train_bc
from recouple_core.policy.checkpoint import Policy, load_policy, save_policy
from recouple_core.policy.config import BCConfig, IQLConfig
from recouple_core.policy.iql import IQL, train_iql

__all__ = [
    "BC",
    "IQL",
    "BCConfig",
    "IQLConfig",
    "Policy",
    "load_policy",
    "save_policy",
    "train_bc",
    "train_iql",
]
