"""Data loading, paths, reward, classifier and DQN training, baselines and evaluation.

Importing this package does not import torch: the loader and path modules are torch-free so
the replay CLI can use them in a serving install.
"""

GYM_ENV_ID = "scenepolicy/NodeLabelling-v0"


def register_envs() -> None:
    """Register ``scenepolicy/NodeLabelling-v0`` with Gymnasium (entry point
    ``scenepolicy.training.gym_env:make_env``, imported only when an env is made); once, later
    calls do nothing. Runs on import of this package when Gymnasium is installed, and is the
    ``gymnasium.envs`` entry-point plugin for Gymnasium versions that load plugins."""
    from gymnasium.envs.registration import register, registry

    if GYM_ENV_ID not in registry:
        register(id=GYM_ENV_ID, entry_point="scenepolicy.training.gym_env:make_env")


try:  # so that `gymnasium.make("scenepolicy/NodeLabelling-v0", homes=..., bundle=...)` works after `import scenepolicy.training`
    register_envs()
except ImportError:  # no gymnasium (a serving install): nothing to register
    pass
