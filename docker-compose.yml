# Production stack: PostgreSQL and Redis for the service, and the labeling CLI as a
# container (`docker-compose run --rm label synth /data/ep1 --needle`).
# Nothing is published on the host: services reach each other on the compose network.
version: "3.8"

services:
  db:
    image: postgres:16
    environment:
      POSTGRES_DB: surgvil
      POSTGRES_USER: surgvil
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U surgvil -d surgvil"]
      interval: 5s
      retries: 10

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      retries: 10

  label:
    build: .
    image: surgvil-label:latest
    profiles: ["tools"]
    command: ["demo", "--out", "/data/demo"]
    volumes:
      - data:/data

volumes:
  pgdata:
  redisdata:
  data:
