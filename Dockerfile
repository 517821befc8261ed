FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/tmp/numba-cache

WORKDIR /src
COPY pyproject.toml README.md ./
COPY app/ ./app/
COPY mapio/ ./mapio/
COPY planner_core/ ./planner_core/
RUN pip install --no-cache-dir . \
    && useradd --create-home --no-log-init --uid 10001 --user-group --shell /usr/sbin/nologin qtree

USER 10001:10001
# Run from the home folder, so the installed package is imported, not /src.
WORKDIR /home/qtree

EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status == 200 else 1)"]

CMD ["uvicorn", "app.main:app", "--host", "0.0.0.0", "--port", "8000", "--workers", "1", "--timeout-graceful-shutdown", "5", "--no-access-log"]
