# One NVIDIA GPU for each ClientApp runtime (needs the NVIDIA Container Toolkit on the host, an
# image built with a CUDA torch wheel, see docs/deployment.md, and `device: cuda` in the experiment):
#   docker compose -f compose.yml [-f compose-tls.yml] -f compose-gpu.yml up -d

x-gpu: &gpu
  deploy:
    resources:
      reservations:
        devices:
          - driver: nvidia
            count: 1
            capabilities: [gpu]

services:
  clientapp-1:
    <<: *gpu
  clientapp-2:
    <<: *gpu
