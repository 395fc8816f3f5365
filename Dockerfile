# One image for every LASP-Stream service; docker-compose.yml picks the service by its command
# (`lasp serve router|replayer|detector|compensator|scorer`, `lasp results ...`).
#
#   docker build -t lasp-stream:latest .        (or: docker compose build)
#   docker run --rm lasp-stream:latest lasp --help
#
# CPU-only torch: the project pins torch==2.13.0, and the PyTorch CPU wheel index (version
# 2.13.0+cpu, which satisfies ==2.13.0) is put first, so no CUDA libraries land in the image.
#
# Two switches for a host that reaches no registry (deploy/container/build.sh sets both; no
# `# syntax=` line, so the classic builder, DOCKER_BUILDKIT=0, needs nothing from a registry):
#   BASE        the base image; any Debian-like image with python3 >= 3.11 and python3-venv
#   WHEELHOUSE  a --find-links location (a folder served over HTTP) holding every runtime
#               wheel and setuptools/wheel; set, pip installs with --no-index from it alone
ARG BASE=python:3.11-slim
FROM ${BASE}

ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ARG WHEELHOUSE=
ARG UID=10001
ARG GID=10001

# MPLCONFIGDIR, XDG_CACHE_HOME and USER keep working when compose runs the image as another
# uid (LASP_UID, which has no passwd entry and no writable home).
ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH \
    MPLCONFIGDIR=/tmp/matplotlib \
    XDG_CACHE_HOME=/tmp/cache \
    USER=lasp

RUN groupadd --gid "$GID" lasp \
    && useradd --uid "$UID" --gid "$GID" --no-create-home --home-dir /app --shell /usr/sbin/nologin lasp \
    && python3 -m venv /opt/venv

WORKDIR /app

# Dependencies first (a layer that survives source edits): torch from the CPU index, then the
# rest of pyproject's pins. The project itself is installed after the sources are copied.
COPY pyproject.toml README.md ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" > /tmp/requirements.txt \
    && if [ -n "$WHEELHOUSE" ]; then \
        pip install --no-index --find-links "$WHEELHOUSE" -r /tmp/requirements.txt; \
    else \
        pip install --index-url "$TORCH_INDEX" "torch==2.13.0" \
        && pip install --extra-index-url "$TORCH_INDEX" -r /tmp/requirements.txt; \
    fi \
    && rm /tmp/requirements.txt

# The sources, installed in place (editable): deploy/profiles and docker-compose.yml are found
# next to the code, as in a checkout. Bytecode is compiled now: the user cannot write /app.
COPY lasp lasp
COPY shared shared
COPY services services
COPY deploy deploy
COPY docker-compose.yml ./
RUN if [ -n "$WHEELHOUSE" ]; then export PIP_NO_INDEX=1 PIP_FIND_LINKS="$WHEELHOUSE"; fi \
    && pip install --no-deps -e . \
    && python -m compileall -q lasp shared services \
    && lasp --help > /dev/null \
    && python -c "import torch, zenoh; assert not torch.cuda.is_available(); print('torch', torch.__version__)"

# /data (the dataroot, mounted read-only) and /runs (run folders) come from docker-compose.yml.
RUN mkdir -p /data /runs && chown lasp:lasp /runs
USER ${UID}:${GID}

# The router's Zenoh port and the metrics ports of docker-compose.yml.
EXPOSE 7447 9100-9108
CMD ["lasp", "--help"]
