"""One decoded frame at every input size the bundle reads: the image bytes are decoded once and
resized and centre-cropped once per tier (the classifier's input; the gate's, resized from the
original as the gate was trained, for gated bundles). What the models read of the frame (its
normalised tensor, its backbone features) is computed on first use and kept, so no stage of a
node step repeats another's work."""

from __future__ import annotations

import numpy as np

from scenepolicy.service.images import MAX_JPEG_SCANS, decode


class Frame:
    def __init__(self, runtime, crop: np.ndarray | None, gate: np.ndarray | None = None,
                 features: np.ndarray | None = None):
        self.rt = runtime
        self.crop = crop  # the classifier's input, uint8 (H, W, 3); None for a frame known by its features alone
        self.gate = gate  # the gate's input, uint8 (h, w, 3), gated bundles
        self._tensor: np.ndarray | None = None
        self._features = features

    @classmethod
    def decode(cls, runtime, data: bytes, max_width: int, max_height: int, max_scans: int = MAX_JPEG_SCANS) -> "Frame":
        spec = runtime.spec
        img = decode(data, max_width, max_height, draft_to=(spec.width, spec.height), max_scans=max_scans)
        return cls(runtime, runtime.crop(img), runtime.gate_crop(img) if runtime.kind == "gated" else None)

    def tensor(self) -> np.ndarray:
        """The classifier's input tensor, float32 (3, H, W)."""
        if self._tensor is None:
            self._tensor = self.rt.normalise(self.crop)
        return self._tensor

    def features(self) -> np.ndarray:
        """The backbone's features of the frame (what the classifier head and a shared-backbone policy read)."""
        if self._features is None:
            self._features = self.rt.features(self.tensor())
        return self._features
