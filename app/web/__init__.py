"""The web process: the HTTP API, the map store, admission and streaming.

- :mod:`app.web.app`: the app factory (``uvicorn --factory app.web.app:create_app``)
  and its lifespan; :mod:`app.web.server` runs it under uvicorn;
- :mod:`app.web.routers`: one router per resource; :mod:`app.web.deps` their
  dependencies;
- :mod:`app.web.middleware`: access log, stream set-up order, body size limit;
- :mod:`app.web.problems`: every error as an RFC 9457 problem;
- :mod:`app.web.store`: the map store (directory, memory, Redis);
- :mod:`app.web.planning`: maps made ready in the planner processes, their
  answers turned to HTTP; :mod:`app.web.pool`: the planner processes themselves;
- :mod:`app.web.streaming`: a stream's items as server-sent events;
- :mod:`app.web.readiness`, :mod:`app.web.openapi`.

It reaches the planner processes only through :mod:`app.protocol`.
"""
