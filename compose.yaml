# Two replicas of the service over one Redis store: a map uploaded through one
# is planned on and streamed through the other, and stays across restarts.
#   docker compose up --build
#   curl -s localhost:8001/readyz; curl -s localhost:8002/maps
# Put a load balancer in front of 8001 and 8002; a client that resumes a stream
# (Last-Event-ID) may land on either replica.

x-planner: &planner
  build: .
  environment:
    QTREE_STORE_URL: redis://redis:6379/0
    QTREE_LOG_LEVEL: info
  volumes:
    # Each replica keeps its own prepared maps (derived data, rebuilt from the store).
    - /data
  depends_on:
    redis:
      condition: service_healthy
  healthcheck:
    test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=4).status == 200 else 1)"]
    interval: 10s
    timeout: 5s
    start_period: 20s
    retries: 3
  stop_grace_period: 10s
  restart: unless-stopped

services:
  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 5
    restart: unless-stopped

  planner-a:
    <<: *planner
    ports:
      - "8001:8000"

  planner-b:
    <<: *planner
    ports:
      - "8002:8000"

volumes:
  redis-data:
