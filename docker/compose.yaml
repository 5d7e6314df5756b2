# docker compose -f docker/compose.yaml up -d
# The access token is printed in the log on first start: docker compose logs handtune
services:
  handtune:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: handtune:0.1.0
    restart: unless-stopped
    ports:
      - "127.0.0.1:8000:8000"   # dashboard + API
      - "127.0.0.1:8080:8080"   # viser hand
    volumes:
      - handtune-data:/data
    # Lets the 30 Hz live loop ask for real-time scheduling (GET /api/live shows what it got).
    cap_add:
      - SYS_NICE
volumes:
  handtune-data:
