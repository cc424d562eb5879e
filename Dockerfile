# nes-pipeline: the `nes` command (simulate, score, optimise) in a slim Python 3.11 image.
#
#   docker build -t nes-pipeline .                        # the `nes` image (last stage)
#   docker build -t nes-dashboard --target dashboard .    # + optuna-dashboard (the lock's), same Optuna
#   docker run --rm nes-pipeline modes /app/study_configs/first_gear_25_throttle.toml
#
# Build-time downloads: the base image and pip packages from PyPI only (every dependency ships wheels:
# numba/llvmlite, psycopg2-binary, scipy, ...; no compiler, no apt packages needed), at the exact versions
# of requirements.lock, as in the README's quick start (docs/environment.md).

FROM python:3.11-slim AS base

# NUMBA_CACHE_DIR: numba's compiled kernels (cache=True); the installed package is read-only for the user.
# NUMBA_CPU_NAME/FEATURES: the kernels are compiled for x86-64-v3 (AVX2 + FMA), not for the build host's CPU,
# so that the kernels compiled into the image serve every x86-64 host of a cluster from about 2015 on
# (docs/deployment.md, "Compiled kernels": its speed against the native target)
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/home/nes/.cache/numba \
    NUMBA_CPU_NAME=x86-64-v3 \
    NUMBA_CPU_FEATURES= \
    MPLCONFIGDIR=/home/nes/.cache/matplotlib \
    MPLBACKEND=Agg

# the cache folders exist (owned by nes) so that a named volume mounted on them is writable
RUN groupadd --gid 1000 nes \
    && useradd --uid 1000 --gid nes --create-home --shell /usr/sbin/nologin nes \
    && mkdir -p /home/nes/.cache/numba /home/nes/.cache/matplotlib \
    && chown -R nes:nes /home/nes/.cache

WORKDIR /app
# the shipped studies, at the same absolute path in every container: `nes worker NAME` reopens a study
# from the path it was launched from (/app/study_configs/...); copied before the install because the
# package carries them too (pipeline/study_configs links here: `nes bench` reads its reference studies)
COPY study_configs ./study_configs
# the package and its dependencies (wheels from PyPI, the locked versions; the check fails the build on
# any other version; --partial: the test extra's packages are not installed)
COPY pyproject.toml README.md nes_text.py requirements.lock ./
COPY tools/check_lock.py ./tools/
COPY pipeline ./pipeline
COPY storage ./storage
RUN pip install -c requirements.lock . && python tools/check_lock.py --partial && rm -rf build *.egg-info


FROM base AS dashboard
# optuna-dashboard beside the Optuna the workers write with (one schema version), at the version the
# lock pins for the `dashboard` extra (tests/test_dashboard.py checks that version on a project study)
RUN pip install -c requirements.lock optuna-dashboard && python tools/check_lock.py --partial
USER nes
EXPOSE 8080
ENTRYPOINT ["optuna-dashboard", "--host", "0.0.0.0", "--port", "8080"]


FROM base AS nes
USER nes
WORKDIR /home/nes
# every kernel variant the shipped studies use, compiled into the image's cache: a container's first trial
# starts without compiling (`nes compile STUDY.toml` adds a study of another drivetrain or number of NESs)
RUN nes compile
ENTRYPOINT ["nes"]
CMD ["--help"]
