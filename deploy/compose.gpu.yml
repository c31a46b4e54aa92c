# The learner on an NVIDIA GPU: a CUDA build of torch in its image and one GPU reserved.
#   docker compose -f docker-compose.yml -f deploy/compose.gpu.yml up -d --build
# Needs the NVIDIA Container Toolkit on the host. FUSION_CUDA_VARIANT names the PyTorch wheel
# index (https://download.pytorch.org/whl/<variant>) that has torch 2.13.0 for your driver.
services:
  learner:
    image: fusionrl:${FUSION_CUDA_VARIANT:-cu128}
    build:
      context: .
      dockerfile: deploy/Dockerfile
      args:
        TORCH_VARIANT: ${FUSION_CUDA_VARIANT:-cu128}
    environment:
      FUSION_LEARNER__DEVICE: cuda
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
