"""The world as a TorchRL env: physics (Eq. 1), reward (Eqs. 4-10, r_a) and what each aircraft senses."""

from .cluster import GliderClusterEnv
from .observation import Layout, datalink_layout, observation_layout
from .reward import RewardConfig

__all__ = ["GliderClusterEnv", "Layout", "RewardConfig", "datalink_layout", "observation_layout"]
