# handtune clinic server: the same entry point as `make serve` and the tests (`handtune serve`).
# Build from the repository root:  docker build -f docker/Dockerfile -t handtune .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    HANDTUNE_FRONTEND_DIR=/app/frontend

RUN useradd --create-home --uid 10001 handtune
WORKDIR /app
COPY pyproject.toml README.md ./
COPY backend ./backend
COPY frontend ./frontend
RUN pip install . && mkdir -p /data && chown handtune:handtune /data

USER handtune
VOLUME ["/data"]
# 8000: dashboard and REST API; 8080: the viser 3D hand
EXPOSE 8000 8080
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4)"]
# Inside the container bind all interfaces; publish the ports on the host's loopback only
# unless the clinic network is trusted (see compose.yaml).
ENTRYPOINT ["handtune", "serve"]
CMD ["--host", "0.0.0.0", "--port", "8000", "--viser-port", "8080", "--data-dir", "/data", "--demo"]
