# Throwaway check that a standard Dockerfile gets the CPU torch wheel from a wheelhouse in its
# build context (deploy/podman/wheelhouse.sh fills wheels/; empty, pip uses the index).
# The bind mount keeps the ~200 MB wheel out of the image's layers.
FROM python:3.11-slim

RUN --mount=type=bind,source=wheels,target=/wheels \
    python -m pip install --no-cache-dir --find-links /wheels torch==2.13.0
RUN python -c "import torch; print('torch', torch.__version__, 'cuda', torch.version.cuda, torch.ones(3).sum().item())"
