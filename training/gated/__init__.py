"""The product: the gated look-around policy that the default bundle serves. The gate
(``gate.py``, ``distilled_gate.py``, run by ``gate_runner.py``), the look-around environment
(``lookaround_env.py``, its Gym task ``lookaround_gym.py``), the trainer (``train_gated.py``) and
the evaluation walk (``gated_eval.py``). The paper's reference method is in ``training/paper``."""
