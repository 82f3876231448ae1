"""The README's scene example and commands stay true."""

import re
import tomllib
from pathlib import Path

from testbed.cli import build_parser
from testbed.scene import parse_scene

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_scene_example_loads():
    block = re.search(r"```toml\n(.*?)```", README.read_text(), re.S).group(1)
    scene = parse_scene(tomllib.loads(block), "README.md")
    assert scene.name == "kiosk_corridor" and len(scene.flows) == 2


def test_readme_commands_exist():
    text = README.read_text()
    commands = set(re.findall(r"`testbed ([a-z-]+)", text))
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert commands <= set(sub.choices), commands - set(sub.choices)
    ci = (README.parent / ".ci" / "run").read_text()
    assert 'pip install -q -e ".[dev,ray]"' in ci and "python -m pytest" in ci
    assert 'pip install -e ".[dev,ray]" && python -m pytest' in text


def test_readme_python_example_runs():
    """The README's closed-loop example runs as written (shipped checkpoint, one episode)."""
    code = re.search(r"```python\n(.*?)```", README.read_text(), re.S).group(1)
    namespace: dict = {}
    exec(compile(code, str(README), "exec"), namespace)
    assert namespace["info"]["outcome"] in ("success", "collision", "timeout")
