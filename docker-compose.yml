# posetrellis deployment: PostgreSQL, Redis, a migrate step, the API, generic workers that scale
# (`docker compose up --scale worker=8`; they also take the shards and merges of distributed
# library builds, `posetrellis library build --distributed` with --out under /data) and one trajectory worker that also runs the periodic
# recovery of lost messages. Stored sequences and results live on the shared `data` volume, which
# every worker must see (on several machines: a shared filesystem mounted at /data).
name: posetrellis

x-app: &app
  build: .
  image: posetrellis:latest
  environment:
    POSETRELLIS_HOME: /data
    POSETRELLIS_DATABASE_URL: postgresql+psycopg://posetrellis:posetrellis@postgres:5432/posetrellis
    POSETRELLIS_BROKER_URL: redis://redis:6379/0
    # the default exemplar library of jobs that name none (the API registers it as "default"; the workers
    # preload it): the one-shot `library` service builds it on the first start (about 20 minutes on two
    # cores) and finds it there afterwards
    POSETRELLIS_LIBRARY: /data/libraries/default.ptlib
  volumes:
    - data:/data
  restart: unless-stopped

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: posetrellis
      POSTGRES_PASSWORD: posetrellis
      POSTGRES_DB: posetrellis
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U posetrellis -d posetrellis"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  migrate:
    <<: *app
    command: ["alembic", "upgrade", "head"]
    restart: "no"
    depends_on:
      postgres:
        condition: service_healthy

  library:
    <<: *app
    command:
      - sh
      - -c
      - test -d /data/libraries/default.ptlib || exec posetrellis library build --preset default --out /data/libraries/default.ptlib
    restart: "no"

  api:
    <<: *app
    command: ["posetrellis", "serve", "--host", "0.0.0.0", "--port", "8000"]
    ports:
      - "8000:8000"
    depends_on:
      migrate:
        condition: service_completed_successfully
      library:
        condition: service_completed_successfully
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/v1/health')"]
      interval: 10s
      timeout: 5s
      retries: 10

  worker:
    <<: *app
    command: ["posetrellis", "worker", "--queues", "frames,library"]
    depends_on:
      migrate:
        condition: service_completed_successfully
      library:
        condition: service_completed_successfully
      redis:
        condition: service_healthy
    healthcheck:
      # every worker has a name of its own (posetrellis-HOST-PID-RANDOM@HOST): this container's answers
      test: ["CMD-SHELL", "celery -A workers.app inspect ping --timeout 5 | grep -q \"@$$HOSTNAME: OK\" || exit 1"]
      interval: 30s
      timeout: 10s
      retries: 5

  trajectory:
    <<: *app
    command: ["posetrellis", "worker", "--queues", "trajectory", "--concurrency", "1", "--beat"]
    depends_on:
      migrate:
        condition: service_completed_successfully
      library:
        condition: service_completed_successfully
      redis:
        condition: service_healthy

volumes:
  data:
  pgdata:
  redisdata:
