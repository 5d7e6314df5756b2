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
# 8000: dashboard, REST API and the 3D hand (proxied under /viewer/, behind the sign-in);
# viser itself listens on the container's loopback (port 8080) and is never published.
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4)"]
# Inside the container bind all interfaces; publish the one port on the host's loopback and
# put a TLS proxy in front of it for the clinic network (docs/security.md, compose.yaml).
ENTRYPOINT ["handtune", "serve"]
CMD ["--host", "0.0.0.0", "--port", "8000", "--viser-port", "8080", "--data-dir", "/data", "--demo"]
