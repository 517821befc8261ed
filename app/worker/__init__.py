"""The planner processes: where every plan, stream, preparation and abstraction is computed.

- :mod:`app.worker.loop`: a process's life (warm up, then jobs from its pipe,
  interleaved a slice at a time);
- :mod:`app.worker.jobs`: what each kind of job does, step by step;
- :mod:`app.worker.maps`: the prepared maps and cost tables it has mapped;
- :mod:`app.worker.warmup`: compiling the kernels (also ``python -m app.worker.warmup``).

It talks to the web process only through :mod:`app.protocol`.
"""
