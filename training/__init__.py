"""Classifier training, per-view arrays, baselines and evaluation; the two policy stacks live in
``training/gated`` (the product) and ``training/paper`` (the paper's reference).

Importing this package does not import torch: the loader and path modules are torch-free so
the replay CLI can use them in a serving install.
"""

NODE_LABELLING_ID = "scenepolicy/NodeLabelling-v0"  # the paper's six-action task (training/paper/gym_env.py)
LOOK_AROUND_ID = "scenepolicy/LookAround-v0"  # the shipped look-around task (training/gated/lookaround_gym.py)
GYM_ENV_ID = NODE_LABELLING_ID
ENTRY_POINTS = {
    NODE_LABELLING_ID: "scenepolicy.training.paper.gym_env:make_env",
    LOOK_AROUND_ID: "scenepolicy.training.gated.lookaround_gym:make_lookaround_env",
}


def register_envs() -> None:
    """Register both environments with Gymnasium (their modules are imported only when an env is
    made); once, later calls do nothing. It is the ``gymnasium.envs`` entry-point plugin, which
    Gymnasium 0.26-0.29 call on ``import gymnasium``; Gymnasium 1.0 dropped plugins, and there
    ``gym.make("scenepolicy.training:scenepolicy/LookAround-v0")`` imports this package, which
    calls it."""
    from gymnasium.envs.registration import register, registry

    for env_id, entry_point in ENTRY_POINTS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry_point)


try:  # so that `gymnasium.make("scenepolicy/LookAround-v0")` works after `import scenepolicy.training`
    register_envs()
except ImportError:  # no gymnasium (a serving install): nothing to register
    pass
