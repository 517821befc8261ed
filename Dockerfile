FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/opt/qtree/numba-cache \
    QTREE_DATA_DIR=/data \
    QTREE_HOST=0.0.0.0 \
    QTREE_PORT=8000

WORKDIR /src
COPY pyproject.toml README.md ./
COPY app/ ./app/
COPY mapio/ ./mapio/
COPY planner_client/ ./planner_client/
COPY planner_core/ ./planner_core/
RUN pip install --no-cache-dir . \
    && useradd --create-home --no-log-init --uid 10001 --user-group --shell /usr/sbin/nologin qtree \
    && mkdir -p /opt/qtree/numba-cache /data \
    && chown 10001:10001 /opt/qtree/numba-cache /data

USER 10001:10001
# Run from the home folder, so the installed package is imported, not /src.
WORKDIR /home/qtree
# Compile the planner's kernels into NUMBA_CACHE_DIR at build time: a container
# on a CPU like the builder's starts warm (and compiles anew, still alive at
# once, where it does not).
RUN python -m app.worker.warmup

# The directory store's maps and the prepared maps: keep them across containers.
VOLUME /data

EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status == 200 else 1)"]

CMD ["qtree-planner", "serve"]
