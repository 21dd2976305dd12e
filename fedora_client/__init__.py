"""FEDORA's Flower ClientApp (``fedora_client.app``)."""

import time

# When this package began to load: the ClientApp's imports are part of what every flwr-clientapp process pays.
LOADING_STARTED = time.time()
