"""Run a function in a forked child and get its result through a pipe (the benchmarks' episodes).

A child forked from a process that never planned can seed OMPL first, as the runner's trials do;
the parent stays untouched. The runner keeps its own copy, which builds error rows from a dead child.
"""

from __future__ import annotations

import os
import pickle
import traceback


def forked(fn, *args) -> tuple[str, object]:
    """``("ok", fn(*args))`` computed in a forked child, or ``("error", message)`` if it raised or died."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: run, send, leave without cleanup handlers
        os.close(r)
        try:
            payload = pickle.dumps(("ok", fn(*args)))
        except BaseException as e:  # noqa: BLE001  (report anything to the parent)
            payload = pickle.dumps(("error", f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=5)}"))
        with os.fdopen(w, "wb") as f:
            f.write(payload)
        os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        data = f.read()
    os.waitpid(pid, 0)
    if not data:
        return ("error", "the child process died without a result")
    return pickle.loads(data)
