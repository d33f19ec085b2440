# Production stack: PostgreSQL, Redis, the API, CPU workers and (profile "gpu") a GPU worker,
# all sharing one data volume. Settings are the SURGVIL_* variables of the README.
#
#   POSTGRES_PASSWORD=... docker-compose up -d                  # API on 127.0.0.1:8000
#   POSTGRES_PASSWORD=... docker-compose --profile gpu up -d    # plus a worker on the GPU
#   docker-compose run --rm api token create --role reviewer --name annotator-1
#
# Only the API is published, on the host's loopback; put a TLS proxy in front of it.
version: "3.8"

x-service-env: &service-env
  SURGVIL_DATA_DIR: /data
  SURGVIL_DATABASE_URL: postgresql+psycopg://surgvil:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@db:5432/surgvil
  SURGVIL_BROKER_URL: redis://redis:6379/0
  SURGVIL_MAX_UPLOAD_MB: ${SURGVIL_MAX_UPLOAD_MB:-4096}
  SURGVIL_DEMO: "false"

x-needs-servers: &needs-servers
  db:
    condition: service_healthy
  redis:
    condition: service_healthy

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

  api:
    build: .
    image: surgvil-label:latest
    command: ["serve", "--no-worker"]
    environment:
      <<: *service-env
      SURGVIL_HOST: 0.0.0.0  # inside the container; published on the host's loopback only
    ports:
      - "127.0.0.1:${SURGVIL_PORT:-8000}:8000"
    volumes:
      - data:/data
    depends_on: *needs-servers
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz')"]
      interval: 10s
      retries: 5

  worker:
    image: surgvil-label:latest
    command: ["worker", "--queues", "cpu,gpu"]
    environment:
      <<: *service-env
      SURGVIL_DEVICE: cpu
    volumes:
      - data:/data
    depends_on: *needs-servers
    deploy:
      replicas: ${SURGVIL_CPU_WORKERS:-2}

  gpu-worker:
    image: surgvil-label:latest
    profiles: ["gpu"]
    command: ["worker", "--queues", "gpu"]
    environment:
      <<: *service-env
      SURGVIL_DEVICE: cuda
    volumes:
      - data:/data
    depends_on: *needs-servers
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

  label:
    image: surgvil-label:latest
    profiles: ["tools"]
    command: ["demo", "--out", "/data/demo"]
    volumes:
      - data:/data

volumes:
  pgdata:
  redisdata:
  data:
