# One image for every FEDORA container: SuperLink, SuperNode and the ServerApp / ClientApp
# runtimes (flower-superexec). Build it through compose, which passes the versions pinned in
# docker/.env:  docker compose -f docker/compose.yml build
# The build context is the repository root; /.dockerignore keeps .git, keys, certificates, docker/.env
# and volumes out of it with either builder (BuildKit or the classic one).
ARG PYTHON_IMAGE
FROM ${PYTHON_IMAGE}

ARG FLWR_VERSION
ARG TORCH_VERSION
ARG TORCH_INDEX_URL
# Where pip finds everything else (docker/.env: PyPI); both are read by pip from the environment.
# make compose-smoke points them at a local wheelhouse on the build network.
ARG PIP_INDEX_URL
ARG PIP_TRUSTED_HOST
# The default user; compose runs the containers as the host user that owns the mounted files.
ARG APP_UID=49999

SHELL ["/bin/bash", "-o", "pipefail", "-c"]

RUN if [[ -z "${FLWR_VERSION}" || -z "${TORCH_VERSION}" || -z "${TORCH_INDEX_URL}" ]]; then \
        echo "FLWR_VERSION, TORCH_VERSION and TORCH_INDEX_URL are unset: build with docker compose (docker/.env)" >&2; \
        exit 1; \
    fi

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    HOME=/tmp \
    FLWR_HOME=/tmp/flwr-home \
    MPLBACKEND=Agg \
    FLWR_DISABLE_RUNTIME_DEPENDENCY_INSTALLATION=1

# torch first, from its own index, so the CPU (or CUDA) build is the one that stays installed.
RUN python -m pip install --no-deps "torch==${TORCH_VERSION}" --index-url "${TORCH_INDEX_URL}"

# Everything else pinned in docker/requirements.lock (made from the tested .venv by
# docker/lock-requirements.sh), without Flower's simulation extra (Ray): containers use the
# deployment runtime only. --no-deps: an unpinned dependency fails pip check instead of floating.
# Then what torch itself requires beyond the lock, from its index: nothing for the CPU wheel, the
# CUDA libraries (pinned by torch) for a CUDA one.
COPY docker/requirements.lock /tmp/fedora-requirements.lock
RUN grep -qx "flwr==${FLWR_VERSION}" /tmp/fedora-requirements.lock \
        || { echo "docker/requirements.lock does not pin flwr==${FLWR_VERSION}: run make docker-lock" >&2; exit 1; } \
    && python -m pip install --no-deps -r /tmp/fedora-requirements.lock \
    && python -m pip install "torch==${TORCH_VERSION}" --index-url "${TORCH_INDEX_URL}" \
        -c /tmp/fedora-requirements.lock \
    && python -m pip check \
    && rm /tmp/fedora-requirements.lock

WORKDIR /app/src
COPY . /app/src
RUN python -m pip install --no-deps --no-build-isolation /app/src \
    && useradd --uid "${APP_UID}" --home-dir /tmp --no-create-home --shell /usr/sbin/nologin app \
    && mkdir -p /app/state /app/data /app/runs /app/certs \
    && chown app:app /app/state /app/data /app/runs

WORKDIR /app
USER ${APP_UID}
CMD ["flower-superlink", "--help"]
