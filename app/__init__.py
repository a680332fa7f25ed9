"""The Wall Studio web app (viser) and its command line, by concern.

The rule: ``app/<concern>/X.py`` is logic (no viser GUI, testable without a browser);
``app/panels/X.py`` is its view (builds one part of a browser's GUI and calls the logic).

- ``app/live/``: the live robot loop: the control thread (``sim_loop``), the operator lock and
  connected browsers (``session``), the teleop command, what each tick publishes (``snapshot``,
  ``latest``), thread priorities, the render twin, camera streaming (``camera_feed``) and the
  MuJoCo-to-viser scene mirror.
- ``app/recording/``: recording episodes (``controller``), reviewing and annotating them, and the
  dataset browser's model (``datasets``).
- ``app/jobs/``: background training jobs: what a job runs (``spec``), the SQLite registry, run-folder
  files, and evaluation during training (``eval_curve``).
- ``app/rollouts/``: a policy driving the sim: the closed-loop engine, the live-robot driver, the
  policy worker process, headless evaluation, oracles, offline error and asking the model.
- ``app/cli/``: every ``wall-studio`` command's parser and handler.
- ``app/panels/``: the views (one module per panel; ``client_view`` puts one browser's together).
- ``app/studio.py``: the studio's Python API every panel calls; ``app/server.py``: the viser server
  around it; ``app/errors.py``: :class:`~app.errors.AppError`.

Each subpackage's ``__init__`` is its public API: what the other packages import from it.
"""
