"""``nes COMMAND`` imports the module of its own command only (``pipeline.cli.main.COMMANDS``): the analysis and
the plots stay unimported for a worker, a launcher or a query."""

from __future__ import annotations

import subprocess
import sys

import pytest


def test_a_command_imports_its_own_module_only(tmp_path):
    code = (
        "import sys; from pipeline.cli.main import main; "
        f"main(['studies', '--storage', 'sqlite:///{tmp_path / 's.db'}']); "
        "print(sorted(m for m in sys.modules if m.startswith('pipeline.cli.')), "
        "'pipeline.analysis' in sys.modules, 'matplotlib' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.splitlines() == [
        f"no studies in sqlite:///{tmp_path / 's.db'}",
        "['pipeline.cli.common', 'pipeline.cli.main', 'pipeline.cli.study'] False False",
    ]


def test_an_unknown_command_lists_every_command(capsys):
    from pipeline.cli.main import main

    with pytest.raises(SystemExit) as exit:
        main(["frobnicate"])
    assert exit.value.code == 2
    err = capsys.readouterr().err
    for command in ("modes", "study", "worker", "analyze", "report", "compile", "health"):
        assert f"'{command}'" in err
