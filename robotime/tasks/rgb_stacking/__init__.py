"""RGB-stacking, the benchmark of Lee et al. (CoRL 2021), from dm-robotics components.

``env.RGBStackingEnv`` is the gymnasium environment (registered by ``import robotime`` as
``robotime/RGBStacking-v0``); dm_robotics is imported only when one is built.
"""
