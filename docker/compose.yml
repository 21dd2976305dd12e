# FEDORA as a Flower deployment, one container per component (Flower's "process" isolation):
#   superlink      Fleet, Control and Runtime APIs on one port (9091), state in a database
#   serverapp      flower-superexec: runs each submitted ServerApp (flwr-serverapp) against the SuperLink
#   supernode-N    one per client: connects to the SuperLink, holds the client's node-config
#   clientapp-N    flower-superexec: runs that client's ClientApp (flwr-clientapp); only it sees the data
# This file runs without TLS, for a first look on one machine; add compose-tls.yml for TLS and
# SuperNode authentication (see docs/deployment.md). Versions and image tag: docker/.env.
#
# To add a client: copy the supernode-2 and clientapp-2 blocks as supernode-3 / clientapp-3, change
# every "2" / "001" in them, and add a "client-3" network at the bottom (and, with TLS, the
# supernode-3 block of compose-tls.yml).
name: fedora

x-fedora: &fedora
  image: ${FEDORA_IMAGE:?set in docker/.env}:${FEDORA_TAG:?set in docker/.env}
  pull_policy: never  # built locally from docker/Dockerfile
  user: "${FEDORA_UID:-49999}:${FEDORA_GID:-49999}"  # the host user owning ./volumes: export FEDORA_UID=$(id -u) FEDORA_GID=$(id -g)

x-supernode: &supernode
  <<: *fedora
  entrypoint: ["flower-supernode"]
  # Back after a crash (measured: a SuperNode SIGKILLed by the host is restarted and, with TLS, admitted
  # again once its old heartbeat expired). No policy restarts a container after `docker kill` or
  # `docker stop`: Docker counts those as manual stops (`docker compose start` brings it back).
  restart: unless-stopped
  depends_on:
    - superlink

x-clientapp: &clientapp
  <<: *fedora
  entrypoint: ["flower-superexec"]
  restart: unless-stopped

services:
  superlink:
    <<: *fedora
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        PYTHON_IMAGE: ${PYTHON_IMAGE:?set in docker/.env}
        FLWR_VERSION: ${FLWR_VERSION:?set in docker/.env}
        TORCH_VERSION: ${TORCH_VERSION:?set in docker/.env}
        TORCH_INDEX_URL: ${TORCH_INDEX_URL:?set in docker/.env}
        PIP_INDEX_URL: ${PIP_INDEX_URL:?set in docker/.env}
        PIP_TRUSTED_HOST: ${PIP_TRUSTED_HOST-}  # an http:// index needs its host here (make compose-smoke)
    entrypoint: ["flower-superlink"]
    command:
      - --insecure
      - --isolation=process
      - --disable-runtime-dependency-installation
      - --database=/app/state/state.db
      - --host=0.0.0.0
      - --port=9091
    volumes:
      - ${FEDORA_VOLUMES:-./volumes}/superlink-state:/app/state
    ports:
      - "127.0.0.1:9091:9091"  # insecure: this machine only; compose-tls.yml publishes it to the network
    networks:
      - federation
    restart: unless-stopped

  serverapp:
    <<: *fedora
    entrypoint: ["flower-superexec"]
    command:
      - --insecure
      - --runtime-api-address=superlink:9091
    volumes:
      # config-file and run-dir of `flwr run` are paths in here, e.g. /app/runs/config.yaml
      - ${FEDORA_VOLUMES:-./volumes}/runs:/app/runs
    networks:
      - federation
    restart: unless-stopped
    depends_on:
      - superlink

  supernode-1:
    <<: *supernode
    command:
      - --insecure
      - --superlink=${FEDORA_SUPERLINK:-superlink:9091}
      - --isolation=process
      - --host=0.0.0.0
      - --port=9094
      - --node-config=dataset-path='/app/data/client_000.npz' client-name='client-000' state-dir='/app/state'
    networks:
      - federation
      - client-1

  clientapp-1:
    <<: *clientapp
    command:
      - --insecure
      - --runtime-api-address=supernode-1:9094
    volumes:
      # the ClientApp reads dataset-path and writes state-dir of its SuperNode's node-config
      - ${FEDORA_VOLUMES:-./volumes}/client-000/data:/app/data:ro
      - ${FEDORA_VOLUMES:-./volumes}/client-000/state:/app/state
    networks:
      - client-1
    depends_on:
      - supernode-1

  supernode-2:
    <<: *supernode
    command:
      - --insecure
      - --superlink=${FEDORA_SUPERLINK:-superlink:9091}
      - --isolation=process
      - --host=0.0.0.0
      - --port=9094
      - --node-config=dataset-path='/app/data/client_001.npz' client-name='client-001' state-dir='/app/state'
    networks:
      - federation
      - client-2

  clientapp-2:
    <<: *clientapp
    command:
      - --insecure
      - --runtime-api-address=supernode-2:9094
    volumes:
      - ${FEDORA_VOLUMES:-./volumes}/client-001/data:/app/data:ro
      - ${FEDORA_VOLUMES:-./volumes}/client-001/state:/app/state
    networks:
      - client-2
    depends_on:
      - supernode-2

networks:
  federation: {}
  # One private network per client: only its own ClientApp runtime can reach a SuperNode's runtime API.
  client-1:
    internal: true
  client-2:
    internal: true
