"""The paper's reference method: Algorithm 1's reward (``reward.py``), Algorithm 2's training paths
and the Table I DQN (``paper_task.py``, ``dqn.py``, ``train_policy.py``), its policy networks
(``policy_model.py``), the walk that runs them and the VSM baseline (``walk.py``), and its
six-action Gym task (``gym_env.py``). The shipped policy is the gated one in ``training/gated``."""
