"""The one way this project opens an ONNX Runtime session: the service, export's parity checks,
training, evaluation and the benchmarks all call ``open_session``.

The thread count is set deliberately and intra/inter-op spinning is off: two spinning sessions
on two cores starve each other, and every caller already runs one session per thread it wants.
Graphs run sequentially with every graph optimisation ORT has, and its warnings are silenced
(the exporters' graphs trigger harmless ones on every load). onnxruntime is imported only when a
session is opened, so the torch-free core stays importable without it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

CPU_ONLY = ("CPUExecutionProvider",)
ERRORS_ONLY = 3  # ORT's log severity: 0 verbose .. 4 fatal


def session_options(threads: int = 1):
    """``onnxruntime.SessionOptions`` for ``threads`` intra-op threads, one inter-op thread, no spinning."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = int(threads)
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    options.add_session_config_entry("session.inter_op.allow_spinning", "0")
    options.log_severity_level = ERRORS_ONLY
    return options


def open_session(path: str | Path, threads: int = 1, providers: Sequence[str] = CPU_ONLY):
    """An ``onnxruntime.InferenceSession`` on the graph at ``path`` with ``session_options(threads)``;
    ``providers`` in order of preference (CPU only unless the caller asks for more)."""
    import onnxruntime as ort

    return ort.InferenceSession(str(path), sess_options=session_options(threads), providers=list(providers))
