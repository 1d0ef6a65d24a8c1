# The REST service (with its dashboard) and the job runner on PostgreSQL, on one host.
#   export PHYSEME_DB_PASSWORD=...            # required
#   docker compose -p physeme -f deploy/compose/compose.yaml up -d --build
#   docker compose -p physeme -f deploy/compose/compose.yaml exec api \
#       physeme token create admin --role admin
#   open http://127.0.0.1:8080/ and sign in with that token
# `physeme serve` migrates the database at start-up; the runner waits for it (healthy).

x-physeme: &physeme
  image: physeme:0.1.0
  build:
    context: ../..
    dockerfile: deploy/container/Dockerfile
  environment: &physeme-env
    PHYSEME_STORE_URL: postgresql+psycopg://physeme:${PHYSEME_DB_PASSWORD:?set PHYSEME_DB_PASSWORD}@postgres:5432/physeme
    PHYSEME_API_DATA_ROOTS: /var/lib/physeme
    PHYSEME_WEB_SEQUENCE_ROOTS: /var/lib/physeme/sequences
  volumes:
    - physeme-data:/var/lib/physeme
  restart: unless-stopped

services:
  postgres:
    image: postgres:15-bookworm
    environment:
      POSTGRES_DB: physeme
      POSTGRES_USER: physeme
      POSTGRES_PASSWORD: ${PHYSEME_DB_PASSWORD:?set PHYSEME_DB_PASSWORD}
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U physeme -d physeme"]
      interval: 5s
      timeout: 5s
      retries: 12
    restart: unless-stopped

  api:
    <<: *physeme
    command: ["serve", "--host", "0.0.0.0", "--port", "8080"]
    ports:
      - "127.0.0.1:8080:8080"
    depends_on:
      postgres:
        condition: service_healthy

  runner:
    <<: *physeme
    command: ["runner", "serve", "--workers", "4"]
    environment:
      <<: *physeme-env
      PHYSEME_WORKER_THREADS: "1"
    depends_on:
      api:
        condition: service_healthy
    stop_grace_period: 60s

volumes:
  postgres-data:
  physeme-data:
