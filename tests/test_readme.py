"""The README's code blocks that claim to run as written do run."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _block_after(heading: str) -> str:
    text = README.read_text()
    section = text[text.index(heading):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_bring_your_own_simulator_runs_as_written():
    scope: dict = {}
    exec(compile(_block_after("### Bring your own simulator"), "README.md", "exec"), scope)  # noqa: S102
    env, td = scope["env"], scope["td"]
    masses = [e.transform.simulator().m for e in env.base_env._envs]
    assert masses == [0.5 + float(t) for t in td["theta"].flatten()]
    env.close()
