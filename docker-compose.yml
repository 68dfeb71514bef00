# PostgreSQL + the API + one training worker. `docker compose up` brings up the store,
# migrates it, serves on :8000 and streams a worker's `path` model into it. How a crash is
# contained and the limits an operator sets: docs/operating.md.
services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: qstore
      POSTGRES_PASSWORD: qstore
      POSTGRES_DB: qstore
    restart: unless-stopped
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U qstore -d qstore"]
      interval: 2s
      retries: 30

  api:
    build: .
    environment:
      QSTORE_DATABASE_URL: postgresql+psycopg://qstore:qstore@postgres:5432/qstore
    # two API processes on one port; the schema is upgraded once, before they start. The
    # supervisor replaces a worker that dies; the container restarts if the supervisor does.
    command: ["qstore", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "2"]
    restart: unless-stopped
    ulimits:
      nofile: {soft: 65536, hard: 65536}   # QSTORE_MAX_CONNECTIONS defaults to this less 256
    ports:
      - "8000:8000"
    depends_on:
      postgres:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/ready')"]
      interval: 2s
      retries: 30

  worker:
    build: .
    command: ["qstore", "train", "--server", "http://api:8000", "--size", "8", "--task", "path",
              "--no-progress"]
    depends_on:
      api:
        condition: service_healthy

volumes:
  pgdata:
