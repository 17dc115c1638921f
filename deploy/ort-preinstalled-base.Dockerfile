# A base image with onnxruntime preinstalled system-wide: what a JetPack 6 base with NVIDIA's
# onnxruntime-gpu looks like to the Dockerfile (python3 imports onnxruntime from
# /usr/local/lib/python3.X/dist-packages, where pip puts NVIDIA's wheel on a JetPack image).
# `make image-test` builds it on the local Debian base and then the service image on it with
# --build-arg ORT_PREINSTALLED=1 (scripts/image_test.sh --ort-preinstalled):
#
#   docker build -f deploy/ort-preinstalled-base.Dockerfile --build-arg BASE=scenepolicy-base:bookworm-amd64 \
#       -t scenepolicy-base:ort-preinstalled-amd64 deploy
#
# The base has no pip of its own (like the Debian base it starts from): a throw-away environment
# installs the pinned wheels into the system's dist-packages and is deleted in the same layer.
ARG BASE=python:3.11-slim
FROM ${BASE}
COPY requirements-ort-base.txt /tmp/requirements-ort-base.txt
RUN set -e; \
    site=$(python3 -c 'import sys; print(f"/usr/local/lib/python3.{sys.version_info[1]}/dist-packages")'); \
    python3 -m venv /tmp/pip-env; \
    /tmp/pip-env/bin/pip install --no-cache-dir --disable-pip-version-check --target "$site" -r /tmp/requirements-ort-base.txt; \
    rm -rf /tmp/pip-env /tmp/requirements-ort-base.txt "${site:?}/bin"
# from / so that nothing in the working folder shadows the system's packages
WORKDIR /
RUN python3 -c "import onnxruntime, numpy; print('system onnxruntime', onnxruntime.__version__, 'numpy', numpy.__version__, onnxruntime.__file__)"
