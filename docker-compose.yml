# A study on PostgreSQL with N workers and optuna-dashboard:
#
#   docker compose up --build --scale worker=4        # launcher + 4 workers; dashboard on http://localhost:8080
#   docker compose run --rm launcher study status first_gear_25_throttle
#   docker compose down                                # add -v to delete the database volume too
#
# Every service sees the studies at /app/study_configs (baked into the image; mount ./study_configs there
# to run your own): `nes worker` reopens a study from the path the launcher recorded.  The password below
# is for this private network only; set NES_DB_PASSWORD in the environment (or an .env file) to change it.

x-nes: &nes
  build: {context: ., target: nes}
  image: nes-pipeline
  environment:
    NES_STORAGE: postgresql+psycopg2://nes:${NES_DB_PASSWORD:-nes}@postgres:5432/nes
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
      POSTGRES_PASSWORD: ${NES_DB_PASSWORD:-nes}
      POSTGRES_DB: nes
    volumes:
      - pgdata:/var/lib/postgresql/data
    ports:
      - "5432:5432"          # workers on other machines connect here
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U nes -d nes"]
      interval: 2s
      timeout: 3s
      retries: 30

  launcher:                  # records the study, explores with the workers, runs the later stages
    <<: *nes
    command: ["study", "launch", "/app/study_configs/${NES_STUDY:-first_gear_25_throttle}.toml"]
    restart: "no"

  worker:                    # `--scale worker=N`; exits 0 when the stage's budget is met
    <<: *nes
    command: ["worker", "${NES_STUDY:-first_gear_25_throttle}"]
    # started before the launcher has recorded the study, a worker exits 2 ("no study named ..."): retry
    restart: on-failure:20

  dashboard:
    build: {context: ., target: dashboard}
    image: nes-dashboard
    command: ["postgresql+psycopg2://nes:${NES_DB_PASSWORD:-nes}@postgres:5432/nes"]
    ports:
      - "8080:8080"
    depends_on:
      postgres: {condition: service_healthy}

volumes:
  pgdata:
  numba-cache:
