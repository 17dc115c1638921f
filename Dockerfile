# syntax=docker/dockerfile:1
# scenepolicy HTTP service: ONNX Runtime (CPU) + FastAPI, no torch. Serves models/default.
#
#   make models                                   # writes models/default first (the build copies it)
#   docker build -t scenepolicy .
#   docker run --rm -p 8000:8000 scenepolicy
#   docker run --rm -p 8000:8000 -e SCENEPOLICY_STORE=redis://redis:6379/0 \
#       -e SCENEPOLICY_API_KEYS='["change-me-long-key"]' scenepolicy
#
# Settings are flags of `scenepolicy serve` (append them to `docker run ... scenepolicy`) or
# SCENEPOLICY_* environment variables (see service/settings.py). The port is published beyond
# loopback, so set API keys (--api-key / --keys-file) on anything reachable from a network.
# Several replicas behind a load balancer need --store redis://... (no stickiness needed).
#
# Jetson (JetPack 6, L4T r36.x, Ubuntu 22.04, Python 3.10):
#   PyPI has only CPU onnxruntime wheels for aarch64 (this image builds and runs on a Jetson
#   as is, CPU only). For the GPU (CUDA / TensorRT execution providers) build on NVIDIA's
#   images instead, which carry a Jetson onnxruntime-gpu build:
#       docker build --build-arg BASE=dustynv/onnxruntime:r36.2.0 --build-arg ORT_PREINSTALLED=1 -t scenepolicy:jetson .
#   (or nvcr.io/nvidia/l4t-jetpack:r36.x plus the onnxruntime-gpu wheel from NVIDIA's Jetson
#   wheel index), and run with the NVIDIA runtime:
#       docker run --rm --runtime nvidia -p 8000:8000 -v scenepolicy-trt:/models/default/trt_cache scenepolicy:jetson
#   The service picks TensorRT > CUDA > CPU from what onnxruntime offers and reports the
#   active provider in /readyz and the log (onnxruntime falls back to CPU silently otherwise).
#   The first start builds TensorRT engines (minutes on an Orin) before /readyz turns ready;
#   the volume keeps the engine cache across restarts.

ARG BASE=python:3.10-slim

FROM ${BASE} AS build
ARG ORT_PREINSTALLED=0
WORKDIR /src
COPY pyproject.toml README.md* ./
COPY scenepolicy ./scenepolicy
COPY service ./service
# Only the serve extra: fastapi, uvicorn, onnxruntime, redis, prometheus-client (no torch).
RUN python -m pip install --no-cache-dir --upgrade pip \
 && if [ "$ORT_PREINSTALLED" = "1" ]; then \
      python -m pip wheel --no-cache-dir --wheel-dir /wheels . \
      && python -m pip wheel --no-cache-dir --wheel-dir /wheels "fastapi>=0.110" "uvicorn>=0.27" "pydantic-settings>=2.1" \
           "python-multipart>=0.0.18" "redis>=5.0" "prometheus-client>=0.19" "httpx>=0.25"; \
    else \
      python -m pip wheel --no-cache-dir --wheel-dir /wheels ".[serve]"; \
    fi

FROM ${BASE}
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    OMP_NUM_THREADS=1 \
    SCENEPOLICY_BUNDLE=/models/default \
    SCENEPOLICY_HOST=0.0.0.0 \
    SCENEPOLICY_PORT=8000
COPY --from=build /wheels /wheels
RUN python -m pip install --no-cache-dir /wheels/*.whl && rm -rf /wheels \
 && python -c "import service.app, onnxruntime; import importlib.util as u; assert u.find_spec('torch') is None" \
 && useradd --system --uid 10001 --home-dir /nonexistent --shell /usr/sbin/nologin scenepolicy
COPY --chown=root:root models/default /models/default
# The TensorRT engine cache (GPU images only) is the one place the service writes.
RUN mkdir -p /models/default/trt_cache && chown scenepolicy /models/default/trt_cache
USER scenepolicy
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=3s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('SCENEPOLICY_PORT', '8000'), timeout=2)"]
STOPSIGNAL SIGTERM
# Exec form: `scenepolicy serve` is PID 1 and runs uvicorn in-process, so SIGTERM reaches
# uvicorn, which finishes in-flight requests and exits.
ENTRYPOINT ["scenepolicy", "serve"]
CMD []
