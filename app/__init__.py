"""qtree-planner: anytime path planning over quadtree abstractions, served over HTTP.

Three kinds of process run this package's code, each in a subpackage of its own:

- :mod:`app.web`: the web process (FastAPI under uvicorn): routes, the map store,
  admission, streaming;
- :mod:`app.worker`: the planner processes, where every planner_core call of the
  service runs;
- :mod:`app.cli`: the ``qtree-planner`` command line (it starts the web process, or
  plans in its own).

What they share sits here: the API's contract (:mod:`app.schemas`) and the answers
made from planner objects (:mod:`app.answers`), the messages between web and worker
processes (:mod:`app.protocol`), request inputs and their errors (:mod:`app.inputs`,
:mod:`app.errors`), settings, logs, prepared files and atomic writes.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("qtree-planner")
except PackageNotFoundError:  # a checkout that was never installed
    __version__ = "0+unknown"
