# scenepolicy HTTP service: ONNX Runtime + FastAPI, no torch. Serves the bundle in models/default.
#
#   make image                                    # docker build -t scenepolicy . (BASE=... to pick the base)
#   make image-test                               # build on a local base if no registry answers, run, check
#   docker run --rm -p 8000:8000 scenepolicy
#   docker run --rm -p 9000:9000 scenepolicy --port 9000 --api-key change-me-long-key
#   docker run --rm -p 8000:8000 -e SCENEPOLICY_STORE=redis://redis:6379/0 \
#       -e SCENEPOLICY_API_KEYS='["change-me-long-key"]' scenepolicy
#
# Settings are flags of `scenepolicy serve` (append them to `docker run ... scenepolicy`) or
# SCENEPOLICY_* environment variables (see service/settings.py). The healthcheck reads the port
# and host from either (service/healthcheck.py) and asks /readyz, so the container turns healthy
# only once the bundle is loaded and warmed up and the session store answers. The port is
# published beyond loopback: set API keys on anything reachable from a network. Several replicas
# behind a load balancer need --store redis://... (no stickiness needed).
#
# Build arguments:
#   BASE              the base image of both stages: anything with python3 (>= 3.10) and its venv
#                     module. Default the Python 3.11 slim image; without a registry,
#                     scripts/image_base.sh makes a Debian bookworm one locally (debootstrap).
#   ORT_PREINSTALLED  1: use the onnxruntime the base image already has (the virtual environment
#                     sees the base's site-packages) instead of installing the CPU wheel from
#                     deploy/requirements-onnxruntime.txt, with the numpy of
#                     deploy/requirements-ort-preinstalled.txt. For the Jetson GPU image:
#                         docker build --build-arg BASE=<JetPack 6 image with NVIDIA's onnxruntime-gpu> \
#                             --build-arg ORT_PREINSTALLED=1 -t scenepolicy:jetson .
#                         docker run --rm --runtime nvidia -p 8000:8000 \
#                             -v scenepolicy-trt:/models/default/trt_cache scenepolicy:jetson
#                     The service picks TensorRT > CUDA > CPU among the providers onnxruntime
#                     reports, builds the TensorRT engines during warm-up (before /readyz turns
#                     ready: minutes on an Orin, once: the volume keeps the engine cache).
#                     docs/DEPLOY.md has the details.
# No `# syntax=` line: BuildKit would fetch a frontend image from a registry to parse this file.

ARG BASE=python:3.11-slim

FROM ${BASE} AS build
ARG ORT_PREINSTALLED=0
# setuptools (the project's build backend) is pinned too: pip's isolated build reads PIP_CONSTRAINT.
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_CONSTRAINT=/src/deploy/requirements-build.txt
WORKDIR /src
COPY deploy/requirements-serve.txt deploy/requirements-onnxruntime.txt deploy/requirements-ort-preinstalled.txt \
     deploy/requirements-build.txt ./deploy/
RUN set -e; \
    if [ "$ORT_PREINSTALLED" = 1 ]; then \
      python3 -c "import onnxruntime" \
        || { echo "Dockerfile: ORT_PREINSTALLED=1 but python3 in the base image cannot import onnxruntime: pick a base with onnxruntime, or drop the argument" >&2; exit 1; }; \
      python3 -m venv --system-site-packages /opt/venv; \
    else \
      python3 -m venv /opt/venv; \
    fi \
    || { echo "Dockerfile: python3 -m venv failed: the base image needs python3's venv module (Debian/Ubuntu: python3-venv)" >&2; exit 1; }; \
    /opt/venv/bin/pip install --no-cache-dir -r deploy/requirements-serve.txt; \
    if [ "$ORT_PREINSTALLED" != 1 ]; then \
      /opt/venv/bin/pip install --no-cache-dir -r deploy/requirements-onnxruntime.txt; \
    else \
      /opt/venv/bin/pip install --no-cache-dir -r deploy/requirements-ort-preinstalled.txt; \
    fi
COPY pyproject.toml setup.py README.md ./
COPY scenepolicy ./scenepolicy
COPY service ./service
# pip and setuptools leave the environment once it is complete: the image installs nothing at run time.
# The import check runs isolated (-I): the build folder's scenepolicy/ (without service/) must not shadow the install.
RUN /opt/venv/bin/pip install --no-cache-dir --no-deps . \
 && /opt/venv/bin/pip uninstall -q -y pip setuptools \
 && /opt/venv/bin/python -I -c "import importlib.util as u, onnxruntime, scenepolicy.service.app; assert u.find_spec('torch') is None, 'torch in the image'; print('onnxruntime', onnxruntime.__version__, onnxruntime.get_available_providers())"

FROM ${BASE}
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    OMP_NUM_THREADS=1 \
    SCENEPOLICY_BUNDLE=/models/default \
    SCENEPOLICY_HOST=0.0.0.0 \
    SCENEPOLICY_PORT=8000
# The whole bundle folder (manifest + every graph it lists), whatever graphs it holds.
COPY models/default /models/default
# The TensorRT engine cache (GPU images only) is the one place the service writes.
RUN groupadd --system --gid 10001 scenepolicy \
 && useradd --system --uid 10001 --gid 10001 --home-dir /nonexistent --shell /usr/sbin/nologin scenepolicy \
 && mkdir -p /models/default/trt_cache \
 && chown scenepolicy /models/default/trt_cache
COPY --from=build /opt/venv /opt/venv
# Numeric, so the host and Kubernetes runAsNonRoot can check it: scenepolicy:scenepolicy.
USER 10001:10001
EXPOSE 8000
# --start-period: failures while the service starts do not count (a success counts at once);
# a Jetson's first start builds TensorRT engines for minutes: `docker run --health-start-period 20m`.
HEALTHCHECK --interval=10s --timeout=4s --start-period=300s --retries=3 \
    CMD ["python", "-m", "scenepolicy.service.healthcheck"]
STOPSIGNAL SIGTERM
# Exec form: `scenepolicy serve` is PID 1 and runs uvicorn in-process, so SIGTERM reaches
# uvicorn, which finishes in-flight requests and exits.
ENTRYPOINT ["scenepolicy", "serve"]
CMD []
