# A study on PostgreSQL with N workers and optuna-dashboard:
#
#   export NES_DB_PASSWORD="$(openssl rand -base64 24)"  # required: there is no default password
#   docker compose up --build --scale worker=4        # launcher + 4 workers; dashboard on http://127.0.0.1:8080
#   docker compose run --rm launcher study status first_gear_25_throttle
#   docker compose down                                # add -v to delete the database volume too
#
# Every service sees the studies at /app/study_configs (baked into the image; mount ./study_configs there
# to run your own): `nes worker` reopens a study from the path the launcher recorded.  The password comes
# from NES_DB_PASSWORD (the environment or an .env file) and reaches the clients as libpq's PGPASSWORD,
# never inside a URL.  PostgreSQL and the dashboard (which has no authentication) listen on 127.0.0.1
# only: docs/security.md says how to open PostgreSQL to other machines safely.

x-nes: &nes
  build: {context: ., target: nes}
  image: nes-pipeline
  environment:
    NES_STORAGE: postgresql+psycopg2://nes@postgres:5432/nes
    PGPASSWORD: "${NES_DB_PASSWORD:?set NES_DB_PASSWORD (see docs/security.md)}"
    NUMBA_NUM_THREADS: ${NES_THREADS_PER_WORKER:-2}
  volumes:
    - numba-cache:/home/nes/.cache/numba
  depends_on:
    postgres: {condition: service_healthy}

services:
  postgres:
    image: postgres:16-alpine
    environment:
      POSTGRES_USER: nes
      POSTGRES_PASSWORD: "${NES_DB_PASSWORD:?set NES_DB_PASSWORD (see docs/security.md)}"
      POSTGRES_DB: nes
    volumes:
      - pgdata:/var/lib/postgresql/data
    ports:
      - "127.0.0.1:5432:5432"   # this machine only; see docs/security.md before opening it
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U nes -d nes"]
      interval: 2s
      timeout: 3s
      retries: 30

  launcher:                  # records the study, runs the stages; the workers run their trials with it
    <<: *nes
    command: ["study", "launch", "/app/study_configs/${NES_STUDY:-first_gear_25_throttle}.toml"]
    restart: "no"

  worker:                    # `--scale worker=N`; runs every stage's trials, exits 0 when the study is done
    <<: *nes
    command: ["worker", "${NES_STUDY:-first_gear_25_throttle}"]
    # started before the launcher has recorded the study, a worker exits 2 ("no study named ..."): retry
    restart: on-failure:20

  dashboard:
    build: {context: ., target: dashboard}
    image: nes-dashboard
    command: ["postgresql+psycopg2://nes@postgres:5432/nes"]
    environment:
      PGPASSWORD: "${NES_DB_PASSWORD:?set NES_DB_PASSWORD (see docs/security.md)}"
    ports:
      - "127.0.0.1:8080:8080"   # no authentication: keep it on localhost (or reach it by an SSH tunnel)
    depends_on:
      postgres: {condition: service_healthy}

volumes:
  pgdata:
  numba-cache:
