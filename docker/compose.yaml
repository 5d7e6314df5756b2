# docker compose -f docker/compose.yaml up -d
# The address that signs you in as admin is printed in the log on first start:
#   docker compose logs handtune
# Accounts: docker compose exec handtune handtune users add NAME --role clinician --data-dir /data
# One port: the dashboard, the API and the 3D hand (under /viewer/) all sit behind the sign-in.
# For the clinic network, put a TLS proxy in front (docs/security.md) and keep this on loopback.
services:
  handtune:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: handtune:0.1.0
    restart: unless-stopped
    ports:
      - "127.0.0.1:8000:8000"   # dashboard, API and the proxied 3D hand
    volumes:
      - handtune-data:/data
    # Lets the 30 Hz live loop ask for real-time scheduling (GET /api/live shows what it got).
    cap_add:
      - SYS_NICE
volumes:
  handtune-data:
