"""robotime: learning manipulation policies from a suboptimal teacher under a budget of robot time."""

import gymnasium as gym

__version__ = "0.1.0"

if "robotime/MiniStack-v0" not in gym.registry:
    gym.register(id="robotime/MiniStack-v0", entry_point="robotime.tasks.ministack.env:MiniStackEnv")
if "robotime/RGBStacking-v0" not in gym.registry:
    gym.register(id="robotime/RGBStacking-v0", entry_point="robotime.tasks.rgb_stacking.env:RGBStackingEnv")


def __getattr__(name: str):
    """``robotime.load_policy`` without importing JAX on ``import robotime``."""
    if name == "load_policy":
        from robotime.policy import load_policy

        return load_policy
    raise AttributeError(f"module 'robotime' has no attribute {name!r}")
