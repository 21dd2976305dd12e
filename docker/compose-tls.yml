# TLS and SuperNode authentication on top of compose.yml:
#   docker compose -f compose.yml -f compose-tls.yml up -d
# Certificates and keys come from deploy/make-certs.sh (default ./certs next to this file):
#   ca.crt, superlink.crt, superlink.key, public-keys/client-NNN.pub, supernodes/client-NNN.key,
#   superexec/client-NNN.secret (what each SuperNode's runtime API requires of its ClientApp's SuperExec,
#   so no other container on the federation network can pose as that ClientApp)
# The SuperLink certificate must name every address SuperNodes dial: DNS:superlink (this compose
# network) plus the host's public name or IP for SuperNodes on other machines.
# A service's command in this file replaces the one in compose.yml, so each is given in full.

x-fedora: &fedora
  image: ${FEDORA_IMAGE:?set in docker/.env}:${FEDORA_TAG:?set in docker/.env}
  pull_policy: never
  user: "${FEDORA_UID:-49999}:${FEDORA_GID:-49999}"

services:
  superlink:
    command:
      - --ssl-ca-certfile=/app/certs/ca.crt
      - --ssl-certfile=/app/certs/superlink.crt
      - --ssl-keyfile=/app/certs/superlink.key
      - --enable-supernode-auth
      - --isolation=process
      - --disable-runtime-dependency-installation
      - --database=/app/state/state.db
      - --host=0.0.0.0
      - --port=9091
    volumes:
      - ${FEDORA_CERTS:-./certs}/ca.crt:/app/certs/ca.crt:ro
      - ${FEDORA_CERTS:-./certs}/superlink.crt:/app/certs/superlink.crt:ro
      - ${FEDORA_CERTS:-./certs}/superlink.key:/app/certs/superlink.key:ro
    ports: !override
      - "9091:9091"  # with TLS and node authentication, reachable by SuperNodes on other machines

  # Flower 1.42 admits only SuperNodes whose public key was registered through the Control API;
  # this one-shot service registers every key in public-keys/ (already registered ones are skipped).
  register-supernodes:
    <<: *fedora
    entrypoint: ["bash", "/app/src/deploy/register-supernodes.sh"]
    command:
      - --superlink
      - superlink:9091
      - --ca-cert
      - /app/certs/ca.crt
      - --flwr-home
      - /tmp/flwr-admin
      - --wait
      - "120"
      - /app/certs/public-keys
    volumes:
      - ${FEDORA_CERTS:-./certs}/ca.crt:/app/certs/ca.crt:ro
      - ${FEDORA_CERTS:-./certs}/public-keys:/app/certs/public-keys:ro
    networks:
      - federation
    depends_on:
      - superlink

  serverapp:
    command:
      - --root-certificates=/app/certs/ca.crt
      - --runtime-api-address=superlink:9091
    volumes:
      - ${FEDORA_CERTS:-./certs}/ca.crt:/app/certs/ca.crt:ro

  supernode-1:
    command:
      - --superlink=${FEDORA_SUPERLINK:-superlink:9091}
      - --root-certificates=/app/certs/ca.crt
      - --auth-supernode-private-key=/app/certs/supernode.key
      - --isolation=process
      - --host=0.0.0.0
      - --port=9094
      - --node-config=dataset-path='/app/data/client_000.npz' client-name='client-000' state-dir='/app/state'
      - --superexec-auth-secret-file=/app/certs/superexec.secret
    volumes:
      - ${FEDORA_CERTS:-./certs}/ca.crt:/app/certs/ca.crt:ro
      - ${FEDORA_CERTS:-./certs}/supernodes/client-000.key:/app/certs/supernode.key:ro
      - ${FEDORA_CERTS:-./certs}/superexec/client-000.secret:/app/certs/superexec.secret:ro
    depends_on:
      register-supernodes:
        condition: service_completed_successfully

  supernode-2:
    command:
      - --superlink=${FEDORA_SUPERLINK:-superlink:9091}
      - --root-certificates=/app/certs/ca.crt
      - --auth-supernode-private-key=/app/certs/supernode.key
      - --isolation=process
      - --host=0.0.0.0
      - --port=9094
      - --node-config=dataset-path='/app/data/client_001.npz' client-name='client-001' state-dir='/app/state'
      - --superexec-auth-secret-file=/app/certs/superexec.secret
    volumes:
      - ${FEDORA_CERTS:-./certs}/ca.crt:/app/certs/ca.crt:ro
      - ${FEDORA_CERTS:-./certs}/supernodes/client-001.key:/app/certs/supernode.key:ro
      - ${FEDORA_CERTS:-./certs}/superexec/client-001.secret:/app/certs/superexec.secret:ro
    depends_on:
      register-supernodes:
        condition: service_completed_successfully

  clientapp-1:
    command:
      - --insecure  # the runtime API of its SuperNode, on their private network; authenticated by the secret
      - --runtime-api-address=supernode-1:9094
      - --superexec-auth-secret-file=/app/certs/superexec.secret
    volumes:
      - ${FEDORA_CERTS:-./certs}/superexec/client-000.secret:/app/certs/superexec.secret:ro

  clientapp-2:
    command:
      - --insecure  # the runtime API of its SuperNode, on their private network; authenticated by the secret
      - --runtime-api-address=supernode-2:9094
      - --superexec-auth-secret-file=/app/certs/superexec.secret
    volumes:
      - ${FEDORA_CERTS:-./certs}/superexec/client-001.secret:/app/certs/superexec.secret:ro
