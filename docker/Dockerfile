# One image for every FEDORA container: SuperLink, SuperNode and the ServerApp / ClientApp
# runtimes (flower-superexec). Build it through compose, which passes the versions pinned in
# docker/.env:  docker compose -f docker/compose.yml build
# The build context is the repository root (see docker/Dockerfile.dockerignore).
ARG PYTHON_IMAGE
FROM ${PYTHON_IMAGE}

ARG FLWR_VERSION
ARG TORCH_VERSION
ARG TORCH_INDEX_URL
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
RUN python -m pip install "torch==${TORCH_VERSION}" --index-url "${TORCH_INDEX_URL}"

# The project's dependencies from pyproject.toml, without Flower's simulation extra (Ray): containers
# use the deployment runtime only. This layer stays cached until pyproject.toml changes.
COPY pyproject.toml /tmp/fedora-pyproject.toml
RUN python -c "import re, tomllib; deps = tomllib.load(open('/tmp/fedora-pyproject.toml', 'rb'))['project']['dependencies']; print('\n'.join(d for d in deps if not re.match(r'(flwr|torch)\b', d)))" \
        > /tmp/fedora-requirements.txt \
    && python -m pip install "flwr==${FLWR_VERSION}" -r /tmp/fedora-requirements.txt \
    && rm /tmp/fedora-pyproject.toml /tmp/fedora-requirements.txt

WORKDIR /app/src
COPY . /app/src
RUN python -m pip install --no-deps /app/src \
    && useradd --uid "${APP_UID}" --home-dir /tmp --no-create-home --shell /usr/sbin/nologin app \
    && mkdir -p /app/state /app/data /app/runs /app/certs \
    && chown app:app /app/state /app/data /app/runs

WORKDIR /app
USER ${APP_UID}
CMD ["flower-superlink", "--help"]
