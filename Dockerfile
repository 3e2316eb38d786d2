# The dashboard in a container: `docker build -t petc .` then
# `docker run --rm -p 8080-8083:8080-8083 petc` and open http://127.0.0.1:8080/.
# Inside the container it listens on 0.0.0.0 so the published ports reach it;
# do not publish them beyond your machine unless you mean to (no authentication).
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PETC_PRESETS_DIR=/data/presets \
    PETC_TUNE_DIR=/data/tune \
    NUMBA_CACHE_DIR=/tmp/numba-cache

WORKDIR /app
COPY pyproject.toml README.md ./
COPY controller ./controller
COPY server ./server
COPY ui ./ui
COPY presets ./presets
# PIP_NO_CACHE_DIR above: pip leaves no cache in the image.
RUN pip install .

# 8080 dashboard page, 8081 REST API (/docs), 8082 rerun gRPC, 8083 rerun web viewer
EXPOSE 8080 8081 8082 8083
VOLUME ["/data"]

CMD ["petc", "serve", "--host", "0.0.0.0"]
