"""Data loading, paths, reward, classifier and DQN training, baselines and evaluation.

Importing this package does not import torch: the loader and path modules are torch-free so
the replay CLI can use them in a serving install.
"""
