"""Schemathesis hooks (SCHEMATHESIS_HOOKS=schemathesis_hooks, tests/ on PYTHONPATH): the binary image fields and
raw image bodies are drawn from real PNG/JPEG files, since a schema cannot say "decodable image"."""

from __future__ import annotations

import io

import numpy as np
import schemathesis
from hypothesis import strategies as st
from PIL import Image


def _images() -> list[bytes]:
    out = []
    rng = np.random.default_rng(3)
    for i in range(6):
        a = (rng.random((24 + 8 * i, 32, 3)) * 255).astype(np.uint8)
        for fmt in ("PNG", "JPEG"):
            buf = io.BytesIO()
            Image.fromarray(a).save(buf, fmt)
            out.append(buf.getvalue())
    return out


IMAGES = _images()
schemathesis.openapi.format("binary", st.sampled_from(IMAGES))
for _mt in ("image/png", "image/jpeg", "application/octet-stream"):
    schemathesis.openapi.media_type(_mt, st.sampled_from(IMAGES))
