"""recipes/train.py with a pause a test can kill into (not part of the library).

``FPO_TEST_PAUSE=checkpoint:<k>`` pauses inside the k-th checkpoint write, after
the archive is complete under its temporary name and before it is renamed into
place; ``FPO_TEST_PAUSE=final`` pauses at the start of the final evaluation. At the
pause the process creates ``FPO_TEST_MARKER`` and sleeps, so the test can SIGKILL
it at exactly that point. Everything else is the recipe, run as ``__main__``.
"""

import os
import runpy
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _pause():
    Path(os.environ["FPO_TEST_MARKER"]).touch()
    time.sleep(120)


where = os.environ.get("FPO_TEST_PAUSE", "")
if where.startswith("checkpoint:"):
    from torchrl.checkpoint import Checkpoint

    nth, calls = int(where.split(":")[1]), [0]
    publish = Checkpoint._publish_path

    def slow_publish(source, destination):
        calls[0] += 1
        if calls[0] == nth:
            _pause()
        return publish(source, destination)

    Checkpoint._publish_path = staticmethod(slow_publish)
elif where == "final":
    import torchrl_fpo.runs.lifecycle as ckpt

    load = ckpt.load_policy

    def slow_load(*args, **kwargs):
        _pause()
        return load(*args, **kwargs)

    ckpt.load_policy = slow_load

sys.argv = [str(ROOT / "recipes" / "train.py"), *sys.argv[1:]]
runpy.run_path(sys.argv[0], run_name="__main__")
