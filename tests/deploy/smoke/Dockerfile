# Throwaway image for the container smoke test: the standard base, eclipse-zenoh from PyPI.
FROM python:3.11-slim

ARG ZENOH_VERSION=1.10.2
RUN python -m venv /opt/venv \
 && /opt/venv/bin/python -m pip install --no-cache-dir "eclipse-zenoh==${ZENOH_VERSION}"
ENV PATH=/opt/venv/bin:$PATH

WORKDIR /app
COPY zenoh_smoke.py .
ENTRYPOINT ["python", "/app/zenoh_smoke.py"]
