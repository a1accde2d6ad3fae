"""``paperbot serve``: a live web dashboard of run directories, read as ``status``, ``log`` and ``report`` read them.

One concept per module:

- :mod:`.runs` finds the served runs and reads what a page shows of one (read-only, no lock);
- :mod:`.render` turns those readings into HTML fragments (no script or style from elsewhere);
- :mod:`.stream` sends a run's fragments as server-sent events whenever its files change;
- :mod:`.guard` serves only files inside the served run directories;
- :mod:`.token` makes and keeps the token that every control needs;
- :mod:`.app` the routes; :mod:`.serve` runs them on uvicorn.

Starlette and uvicorn come with the ``web`` extra (``pip install 'paperbot[web]'``).
"""
