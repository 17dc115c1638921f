"""Calibrated probabilities: temperature scaling of a linear head's logits, and the expected
calibration error (ECE) that says how far a score is from the accuracy it promises.

A head's scores are calibrated when, among the answers given with score about 0.8, about 80 %
are right. Temperature scaling divides the logits by one number T fitted on held-out data (the
argmax, hence accuracy, is unchanged); ``fold_temperature`` writes 1/T into the linear layer so
the exported graph emits calibrated probabilities itself."""

from __future__ import annotations

import numpy as np

LOG_T_GRID = np.linspace(np.log(0.05), np.log(20.0), 241)


def softmax(logits: np.ndarray) -> np.ndarray:
    z = logits - logits.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def nll(logits: np.ndarray, y: np.ndarray) -> float:
    z = logits - logits.max(axis=1, keepdims=True)
    logp = z - np.log(np.exp(z).sum(axis=1, keepdims=True))
    return float(-logp[np.arange(len(y)), y].mean())


def fit_temperature(logits: np.ndarray, y: np.ndarray) -> float:
    """The T minimising the negative log-likelihood of ``softmax(logits / T)`` (a 1-D grid, then a
    finer one around its best point: robust with the few photos a class may have)."""
    logits, y = np.asarray(logits, np.float64), np.asarray(y, np.int64)
    best = min(LOG_T_GRID, key=lambda lt: nll(logits / np.exp(lt), y))
    fine = np.linspace(best - 0.05, best + 0.05, 41)
    return float(np.exp(min(fine, key=lambda lt: nll(logits / np.exp(lt), y))))


def expected_calibration_error(probs: np.ndarray, y: np.ndarray, bins: int = 15) -> float:
    """Top-label ECE: the share-weighted gap between confidence and accuracy over ``bins`` equal-width bins."""
    probs, y = np.asarray(probs, np.float64), np.asarray(y, np.int64)
    conf, pred = probs.max(1), probs.argmax(1)
    right = (pred == y).astype(np.float64)
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.digitize(conf, edges[1:-1], right=True), 0, bins - 1)
    ece = 0.0
    for b in range(bins):
        m = which == b
        if m.any():
            ece += m.mean() * abs(conf[m].mean() - right[m].mean())
    return float(ece)


def fold_temperature(weight: np.ndarray, bias: np.ndarray, temperature: float) -> tuple[np.ndarray, np.ndarray]:
    """The linear layer whose logits are the given layer's divided by ``temperature``."""
    return weight / temperature, bias / temperature
