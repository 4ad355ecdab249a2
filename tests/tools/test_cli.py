"""`fadm`'s command line: every command's help, and only the module of the command run imported
(`fadm goal` loads neither OpenCV nor matplotlib, which `calibrate` and `plot` bring)."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from fadm_control.tools import cli


@pytest.mark.parametrize("command", [command.name for command in cli.COMMANDS])
def test_every_command_has_its_help(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exited:
        cli.main([command, "--help"])
    assert exited.value.code == 0
    shown = capsys.readouterr().out
    assert shown.startswith(f"usage: fadm {command} ")
    assert next(c.summary for c in cli.COMMANDS if c.name == command) in shown


def test_the_top_help_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    shown = capsys.readouterr().out
    listed = re.findall(r"^ {4}(\w+)", shown, re.MULTILINE)
    assert listed == [command.name for command in cli.COMMANDS], shown


def test_a_command_imports_only_its_own_module() -> None:
    script = (
        "import sys\nfrom fadm_control.tools import cli\n"
        "try:\n    cli.main(['goal', '--help'])\nexcept SystemExit:\n    pass\n"
        "print(' '.join(sys.modules))"
    )
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    loaded = run.stdout.split()
    assert "fadm_control.tools.goals" in loaded
    assert not [m for m in loaded if m.split(".")[0] in ("cv2", "matplotlib")]
    assert "fadm_control.tools.calibrate" not in loaded and "fadm_control.tools.plots" not in loaded
